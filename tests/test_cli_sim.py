"""The `studio` CLI contract of the workcell issue, run as real subprocesses."""
import json
import subprocess
import sys
from pathlib import Path

import cv2

ROOT = Path(__file__).resolve().parents[1]
STUDIO = [sys.executable, "-m", "studio.cli"]
EXAMPLE = ROOT / "tests" / "data" / "hex-12.toml"


def run(*args, check=True):
    p = subprocess.run([*STUDIO, *args], capture_output=True, text=True, cwd=ROOT, timeout=300)
    if check:
        assert p.returncode == 0, p.stderr
    return p


def test_objects_json():
    objs = json.loads(run("objects", "--json").stdout)
    assert len(objs) == 35
    assert set(objs[0]) == {"name", "category", "split", "symmetry"}
    assert sum(o["split"] == "heldout" for o in objs) == 15


def test_sim_check_user_file():
    # the file as the positional argument, the way users type it (`--object` is the same)
    p = run("sim", "check", str(EXAMPLE), "--seed", "7", "--json")
    r = json.loads(p.stdout.strip().splitlines()[-1])
    assert r["object"] == "hex-12" and r["inserted"] is True and r["depth_mm"] > 9.6
    assert {"steps", "sim_time_s"} <= set(r)


def test_sim_check_wants_one_object():
    for args in ((), ("a.toml", "--object", "b.toml")):
        p = run("sim", "check", *args, check=False)
        assert p.returncode == 2 and ("is required" in p.stderr or "not allowed with" in p.stderr), p.stderr


def test_sim_check_notes_a_symmetry_raised_to_the_profiles_own(tmp_path):
    f = tmp_path / "hex-as-2.toml"
    f.write_text(EXAMPLE.read_text().replace("symmetry = 6", "symmetry = 2"))
    p = run("sim", "check", "--object", str(f), "--seed", "7", "--json")
    assert json.loads(p.stdout.strip().splitlines()[-1])["inserted"] is True
    assert "studio: note:" in p.stderr and "symmetry = 6" in p.stderr
    # the same note where a folder of files is loaded (it used to show only for single files)
    (tmp_path / "objs").mkdir()
    (tmp_path / "objs" / "hex-as-2.toml").write_text(f.read_text().replace('name = "hex-12"', 'name = "hex-as-2"'))
    p = run("objects", "distance", str(tmp_path / "objs"))
    assert "studio: note:" in p.stderr and "symmetry = 6" in p.stderr
    # a broken file in a collection's folder: refused before any unit runs, nothing written
    (tmp_path / "objs" / "broken.toml").write_text(EXAMPLE.read_text().replace("depth_mm = 12\n", ""))
    p = run("collect", "dataset", "--objects", str(tmp_path / "objs"), "--out", str(tmp_path / "ds"), check=False)
    assert p.returncode == 2 and "broken.toml" in p.stderr and "depth_mm" in p.stderr
    assert not (tmp_path / "ds").exists()


def test_sim_check_broken_file_names_field(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("".join(l for l in EXAMPLE.read_text().splitlines(True) if not l.startswith("depth_mm")))
    p = run("sim", "check", "--object", str(bad), "--json", check=False)
    assert p.returncode != 0 and "depth_mm" in p.stderr


def test_render_writes_both_views(tmp_path):
    p = run("render", "--object", "hdmi", "--out", str(tmp_path), "--seed", "2")
    files = json.loads(p.stdout)["files"]
    assert len(files) == 2
    for f in files:
        img = cv2.imread(f)
        assert img is not None and img.shape == (96, 96, 3) and img.std() > 5


def test_each_group_module_declares_the_commands_it_registers():
    """`studio CMD` registers only the group modules whose COMMANDS name CMD, so each
    module's COMMANDS must be exactly the top-level commands its register() adds, and
    together they must be every command."""
    import argparse
    import importlib

    from studio.cli import GROUPS, build_parser
    from studio.cli.common import SharedGroups

    every = set()
    for name in GROUPS:
        p = argparse.ArgumentParser()
        sub = p.add_subparsers(dest="cmd")
        m = importlib.import_module(f"studio.cli.{name}")
        m.register(sub, SharedGroups(sub))
        assert set(sub.choices) == set(m.COMMANDS), name
        every |= set(m.COMMANDS)
    full = build_parser()
    assert every == set(next(a for a in full._actions if isinstance(a, argparse._SubParsersAction)).choices)


def test_commands_without_a_policy_start_without_torch():
    """`studio objects`, `studio sim` and `studio collect sweep|wiggle|dataset` need neither
    torch nor the policy's configs: the CLI registers only their own group modules, and of
    the shared `collect` group only the module of the subcommand (2-3 s of imports saved per
    call); `studio collect rollouts` and a bare `studio collect --help` still get the policy's."""
    from studio.cli import GROUPS, wanted_modules

    code = ("import sys; from studio.cli import main, build_parser; rc = main(['objects', 'families']); "
            "build_parser('collect', 'dataset').parse_args(['collect', 'dataset', '--out', 'x']); "
            "sys.exit(10 + rc if 'torch' in sys.modules else rc)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert p.returncode == 0, (p.returncode, p.stderr[-2000:])
    import importlib

    mods = [importlib.import_module(f"studio.cli.{n}") for n in GROUPS]
    names = lambda *a: {m.__name__.rsplit(".", 1)[1] for m in wanted_modules(mods, *a)}  # noqa: E731
    assert names("collect", "sweep") == {"data"} and names("collect", "rollouts") == {"policy"}
    assert names("collect", None) == names("collect", "typo") == {"data", "policy"}
    assert names("nothing", None) == set(GROUPS)
