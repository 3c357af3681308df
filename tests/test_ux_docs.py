"""docs/STUDIO.md's job parameters match the job registry, parameter by parameter: every
parameter is documented, nothing undocumented is listed, and each literal default (numbers,
booleans) equals the one the config dataclasses give (issue 18 §8: lr was documented 1e-4
while 3e-4 ran; rollout_rounds / rollout_fraction were missing)."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

DOC = Path(__file__).resolve().parents[1] / "docs" / "STUDIO.md"


def _documented() -> dict[str, dict[str, str | None]]:
    out = {}
    for m in re.finditer(r"^- \*\*(\w+)\*\*: (.+)$", DOC.read_text(), re.M):
        params = {}
        for p in re.finditer(r"`(\w+)`(?: \[([^\]]*\]?)\])?", m.group(2)):
            params[p.group(1)] = p.group(2)
        out[m.group(1)] = params
    return out


@pytest.mark.parametrize("kind", ["sweep", "train", "finetune", "eval"])
def test_job_params_documented_with_their_defaults(kind):
    from studio.jobs.specs import JOB_KINDS

    doc = _documented()[kind]
    fields = JOB_KINDS[kind].params.model_fields
    assert set(doc) == set(fields), f"{kind}: documented {sorted(doc)} vs registry {sorted(fields)}"
    for name, f in fields.items():
        d, text = f.default, doc[name]
        if isinstance(d, bool):
            assert text == str(d).lower(), f"{kind}.{name}: doc [{text}] vs {d}"
        elif isinstance(d, (int, float)):
            assert text is not None and float(text) == pytest.approx(float(d)), f"{kind}.{name}: doc [{text}] vs {d}"
