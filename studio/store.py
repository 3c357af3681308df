"""The studio's data folder (``--data-dir``, default ``runs/studio``) and name resolution.

Layout::

    DATA_DIR/goals/<object>.json          last registered goal per object (GoalRecord JSON)
    DATA_DIR/objects/<name>.toml          object files added through the API / browser
    DATA_DIR/datasets/<name>/             dataset roots (MCAP episodes + index.sqlite)
    DATA_DIR/checkpoints/<name>.safetensors   fine-tuned / trained policies
    DATA_DIR/jobs/<id>/                   job records (job.json) and work folders (fine-tune data,
                                          a checkpoint until its job succeeded)

Requests name things; they never pass paths. Every name is checked by
`studio.validate.check_name` before it becomes a path under DATA_DIR, so
``"../../etc/passwd"`` is refused with a 400. The command line may add paths (an object
file, a checkpoint) under a name: those are the only paths outside DATA_DIR.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

from policy.checkpoint import DEFAULT_CHECKPOINT
from sim.files import atomic_write_text
from sim.objects import ObjectFileError, ObjectSpec, library_files, load_object_file, parse_object
from studio.errors import BadRequest, Conflict, NotFound
from studio.validate import check_name

GENERALIST = DEFAULT_CHECKPOINT


class Store:
    """Paths and listings under DATA_DIR; plain file operations, safe from any thread."""

    def __init__(self, data_dir: str | Path):
        self.root = Path(data_dir).resolve()
        for sub in ("goals", "objects", "datasets", "checkpoints", "jobs"):
            (self.root / sub).mkdir(parents=True, exist_ok=True)
        self.extra_objects: dict[str, Path] = {}       # name -> path given on the command line
        self.extra_checkpoints: dict[str, Path] = {}

    # ------------------------------------------------------------------ objects
    def add_object_path(self, path: str | Path) -> ObjectSpec:
        """Register a user's object file given on the command line (ObjectFileError if bad)."""
        spec = load_object_file(path, "user")
        self.extra_objects[spec.name] = Path(path).resolve()
        return spec

    def objects(self) -> list[dict]:
        """Library objects, then user objects: [{name, split, category, symmetry, source}]."""
        out = []
        for name, (p, split) in library_files().items():
            out.append({"name": name, "split": split, "source": "library"})
        for p in sorted((self.root / "objects").glob("*.toml")):
            out.append({"name": p.stem, "split": "user", "source": "data-dir"})
        for name in sorted(self.extra_objects):
            out.append({"name": name, "split": "user", "source": "command-line"})
        return out

    def resolve_object(self, name) -> ObjectSpec:
        """An object by name only: library, DATA_DIR/objects, or a command-line file.

        Raises BadRequest for a path-like or malformed name, NotFound for an unknown one,
        Unprocessable (422) when the file does not validate."""
        if not isinstance(name, str) or not name:
            raise BadRequest("object must be a non-empty object name (see GET /api/objects)")
        if "/" in name or "\\" in name or name.endswith(".toml") or ".." in name:
            raise BadRequest(f"object must be a name from GET /api/objects, not a path: {name!r}")
        try:
            if name in self.extra_objects:
                return load_object_file(self.extra_objects[name], "user")
            lib = library_files()
            if name in lib:
                p, split = lib[name]
                return load_object_file(p, split)
            check_name(name, "object")
            p = self.root / "objects" / f"{name}.toml"
            if p.is_file():
                return load_object_file(p, "user")
        except ObjectFileError as e:
            raise BadRequest(str(e), 422) from None
        raise NotFound(f"unknown object {name!r}: not in the library nor in {self.root / 'objects'}")

    def save_object(self, toml_text: str) -> ObjectSpec:
        """Validate object-file text and save it as DATA_DIR/objects/<name>.toml."""
        if not isinstance(toml_text, str) or not toml_text.strip():
            raise BadRequest("toml must be the non-empty text of an object file")
        if len(toml_text) > 200_000:
            raise BadRequest("object file too large (> 200 kB)")
        try:
            spec = parse_object(toml_text, path="<upload>", split="user")
        except ObjectFileError as e:
            raise BadRequest(str(e), 422) from None
        except Exception as e:  # geometry validation may raise other errors on odd shapes
            raise BadRequest(f"object file rejected: {e}", 422) from None
        check_name(spec.name, "object name")
        if spec.name in library_files():
            raise BadRequest(f"object name {spec.name!r} is taken by the built-in library", 409)
        p = self.root / "objects" / f"{spec.name}.toml"
        atomic_write_text(p, toml_text)
        return spec

    # -------------------------------------------------------------------- goals
    def goal_path(self, object_name: str) -> Path:
        return self.root / "goals" / f"{check_name(object_name, 'object')}.json"

    # ----------------------------------------------------------------- datasets
    def dataset_dir(self, name, create: bool = False) -> Path:
        p = self.root / "datasets" / check_name(name, "dataset")
        if create:
            p.mkdir(parents=True, exist_ok=True)
        elif not p.is_dir():
            raise NotFound(f"unknown dataset {name!r} (see GET /api/datasets)")
        return p

    def dataset_names(self) -> list[str]:
        return sorted(p.name for p in (self.root / "datasets").iterdir() if p.is_dir())

    # -------------------------------------------------------------- checkpoints
    def checkpoint_path(self, name, must_exist: bool = True) -> Path:
        """'generalist' (the shipped one), a command-line checkpoint, or DATA_DIR/checkpoints/<name>."""
        if not isinstance(name, str):
            raise BadRequest("checkpoint must be a name (see GET /api/checkpoints)")
        if name in self.extra_checkpoints:
            p = self.extra_checkpoints[name]
        elif name == "generalist":
            p = GENERALIST
        else:
            p = self.root / "checkpoints" / f"{check_name(name, 'checkpoint')}.safetensors"
        if must_exist and not p.is_file():
            raise NotFound(f"checkpoint {name!r} not found ({p.name} does not exist yet)")
        return p

    def checkpoints(self) -> list[dict]:
        out = []
        if GENERALIST.is_file():
            out.append({"name": "generalist", "source": "shipped"})
        for name in sorted(self.extra_checkpoints):
            out.append({"name": name, "source": "command-line"})
        for p in sorted((self.root / "checkpoints").glob("*.safetensors")):
            out.append({"name": p.stem, "source": "data-dir"})
        for c in out:
            side = self.checkpoint_path(c["name"], must_exist=False).with_suffix(".json")
            if side.is_file():
                try:
                    meta = json.loads(side.read_text())
                    c["created_utc"] = meta.get("created_utc")
                    c["n_params"] = meta.get("n_params")
                except (OSError, ValueError):
                    pass
        return out

    def checkpoint_taken(self, name: str) -> str | None:
        """Why `name` cannot be a new checkpoint's name without overwriting, or None."""
        if name == "generalist" or name in self.extra_checkpoints:
            return f"checkpoint {name!r} is the shipped or a command-line checkpoint"
        if self.checkpoint_path(name, must_exist=False).is_file():
            return f"checkpoint {name!r} exists"
        return None

    def free_checkpoint_name(self, base: str, reserved=()) -> str:
        """`base`, else `base-2`, `base-3`, ...: the first name no finished checkpoint and no
        `reserved` one (outputs of queued / running jobs) has, so a default output never
        overwrites anything."""
        base = check_name(base[:56].rstrip("-_") or "checkpoint", "checkpoint")
        name, k = base, 1
        while self.checkpoint_taken(name) or name in reserved:
            k += 1
            name = f"{base}-{k}"
        return name

    def promote_checkpoint(self, staged: str | Path, name: str, overwrite: bool = False) -> Path:
        """Move a finished checkpoint (weights + sidecar) from a job's folder to
        DATA_DIR/checkpoints/<name>; Conflict if that exists and overwrite is False."""
        from policy.checkpoint import sidecar_path

        why = self.checkpoint_taken(name)
        if name == "generalist" or name in self.extra_checkpoints:
            overwrite = False                   # never replaced from a job
        dest = self.root / "checkpoints" / f"{check_name(name, 'checkpoint')}.safetensors"
        if why and not overwrite:
            raise Conflict(f"{why}; the new one stays at {staged} (pass overwrite: true to replace)")
        staged = Path(staged)
        if sidecar_path(staged).is_file():
            os.replace(sidecar_path(staged), sidecar_path(dest))
        os.replace(staged, dest)
        return dest

    def job_dir(self, job_id: str) -> Path:
        p = self.root / "jobs" / check_name(job_id, "job id")
        p.mkdir(parents=True, exist_ok=True)
        return p

    def recover_datasets(self) -> list:
        """`data.episode.recover` over every dataset: episodes a killed writer left as
        ``*.mcap.partial`` become valid ``.mcap`` files (or are quarantined). Returns the
        `RecoveryReport`s of the files it touched."""
        from data.episode import recover

        reports = []
        for name in self.dataset_names():
            reports += [r for r in recover(self.root / "datasets" / name) if r.action != "skipped"]
        return reports
