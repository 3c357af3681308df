import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402


@pytest.fixture(scope="session")
def tiny_ckpt(tmp_path_factory):
    """An untrained (random-weight) policy checkpoint with plausible Δp normalisation:
    enough to drive every code path that loads and runs a policy, fast."""
    import torch

    from policy.checkpoint import save_checkpoint
    from policy.model import DeltaPolicy, PolicyConfig, compute_delta_stats

    torch.manual_seed(0)
    pol = DeltaPolicy(PolicyConfig(width=8, image_size=96, n_samples=2, hidden=32, cond_dim=32))
    rng = np.random.default_rng(0)
    pol.set_normalization(compute_delta_stats(rng.uniform([-0.1, -0.1, -0.12, -0.7], [0.1, 0.1, 0.0, 0.7], (100, 4))))
    path = tmp_path_factory.mktemp("ckpt") / "tiny.safetensors"
    save_checkpoint(path, pol)
    return path


# LeRobot's reader venv (tools/lerobot_venv.sh, ~2 min on a fresh machine) is built in the
# background from the start of the run, at nice 19 so it only takes CPU the tests leave idle;
# tests/test_lerobot.py's fixture waits for it. Cached: on a machine that has it, it returns
# at once.
_LEROBOT_BUILD: dict = {}


def pytest_collection_finish(session):
    import subprocess
    import tempfile
    from pathlib import Path

    if not any(Path(str(item.fspath)).name == "test_lerobot.py" for item in session.items):
        return
    root = Path(__file__).resolve().parents[1]
    log = tempfile.NamedTemporaryFile(prefix="lerobot-venv-", suffix=".log", delete=False)
    _LEROBOT_BUILD["log"] = log.name
    _LEROBOT_BUILD["proc"] = subprocess.Popen(["nice", "-n", "19", "bash", str(root / "tools" / "lerobot_venv.sh")],
                                              cwd=root, stdout=subprocess.DEVNULL, stderr=log)


@pytest.fixture(scope="session")
def lerobot_background_build():
    """A function waiting for the background build (if this run started one): it returns
    (exit code, the build's stderr), or None."""
    def wait(timeout: float):
        proc = _LEROBOT_BUILD.get("proc")
        if proc is None:
            return None
        rc = proc.wait(timeout)
        with open(_LEROBOT_BUILD["log"]) as f:
            return rc, f.read()
    return wait


def pytest_sessionfinish(session, exitstatus):
    import os

    proc = _LEROBOT_BUILD.get("proc")
    if proc is not None and proc.poll() is None:     # a run cut short: no half-built venv is stamped
        proc.terminate()
        proc.wait(30)
    if "log" in _LEROBOT_BUILD:
        os.unlink(_LEROBOT_BUILD["log"])
