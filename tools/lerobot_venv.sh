#!/usr/bin/env bash
# Idempotent, cached: a separate virtual environment (.venv-lerobot) holding LeRobot's own
# dataset reader, so tests/test_lerobot.py can load our exports with `LeRobotDataset`.
#
# Why separate: lerobot-dataset 0.4.4 (the newest on PyPI for Python 3.11) pins
# opencv-python-headless < 4.13, the project uses opencv 5.
# What goes in, and why these versions:
#   torch==2.13.0        the CPU build on this machine's disk (any other spec pulls CUDA builds)
#   lerobot-dataset      LeRobot v3.0 dataset code (module `ledataset`), torch left to us
#   torchcodec==0.13.0   LeRobot's default video decoder; 0.13 is the newest that loads against
#                        torch 2.13 CPU with Debian 12's FFmpeg 5 (0.14+ also need libnvrtc)
#   FFmpeg 5 shared libs torchcodec links against them at run time (Debian packages, apt)
#   a torchvision stub   ledataset imports torchvision at module level, but PyPI's torchvision
#                        wheels need torch's CUDA libraries (libc10_cuda.so) and 0.24+ dropped
#                        the VideoReader that its "pyav" path used, so no real torchvision can
#                        run here. Video frames come from torchcodec; the stub only satisfies
#                        the import and fails loudly if anything calls it.
# Re-running with the same recipe is a no-op (stamp file). Prints the venv's python path last.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${LEROBOT_VENV:-.venv-lerobot}
RECIPE="torch==2.13.0 lerobot-dataset==0.4.4 torchcodec==0.13.0 stub=1"
STAMP="$VENV/.easyinsert-recipe"
# cached: the stamp is written last, after an import check, so its presence means a whole venv
if [[ -f $STAMP && "$(cat "$STAMP")" == "$RECIPE" && -x $VENV/bin/python ]] \
   && compgen -G "$VENV/lib/python*/site-packages/ledataset/datasets/lerobot_dataset.py" >/dev/null \
   && ldconfig -p | grep -q 'libavcodec\.so\.[0-9]'; then
  echo "$VENV/bin/python"
  exit 0
fi
t0=$(date +%s)
# FFmpeg shared libraries for torchcodec (Debian 12 names; skipped when present)
if ! ldconfig -p | grep -q 'libavcodec\.so\.[0-9]'; then
  echo "lerobot_venv: apt-get install FFmpeg libraries" >&2
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq >/dev/null
  pkgs=()
  for stem in libavcodec libavformat libavutil libswscale libswresample libavdevice libavfilter; do
    p=$(apt-cache search --names-only "^${stem}[0-9]+\$" | awk '{print $1}' | sort -V | tail -1)
    [[ -n $p ]] && pkgs+=("$p")
  done
  apt-get install -y -qq --no-install-recommends "${pkgs[@]}" >/dev/null
fi
PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null || PY=python3
rm -rf "$VENV"
"$PY" -m venv "$VENV"
"$VENV/bin/python" -m pip install -q --upgrade pip 2>&1 | grep -v '^WARNING: Location' >&2 || true
"$VENV/bin/pip" install -q torch==2.13.0 2>&1 | grep -v '^WARNING: Location' >&2 || true
"$VENV/bin/pip" install -q lerobot-dataset==0.4.4 2>&1 | grep -v '^WARNING: Location' >&2 || true
"$VENV/bin/pip" install -q --no-deps torchcodec==0.13.0 2>&1 | grep -v '^WARNING: Location' >&2 || true
SITE=$("$VENV/bin/python" -c "import sysconfig; print(sysconfig.get_paths()['purelib'])")
mkdir -p "$SITE/torchvision"
cat > "$SITE/torchvision/__init__.py" <<'EOF'
"""Stand-in for torchvision in EasyInsert's LeRobot reader venv (tools/lerobot_venv.sh).

lerobot-dataset imports torchvision at module level; no torchvision wheel runs against the
CPU torch here. Videos are decoded by torchcodec; anything that reaches this stub fails."""
from . import io, transforms  # noqa: F401


def set_video_backend(backend):
    raise RuntimeError(f"torchvision stub: video backend {backend!r} is unavailable; use torchcodec")
EOF
echo '"""torchvision.io stub: no VideoReader (use torchcodec)."""' > "$SITE/torchvision/io.py"
cat > "$SITE/torchvision/transforms.py" <<'EOF'
"""torchvision.transforms stub: ToTensor is used by LeRobot only for image-dtype features."""


class ToTensor:
    def __call__(self, pic):
        raise RuntimeError("torchvision stub: image-dtype features are not supported here")
EOF
"$VENV/bin/python" -c "import ledataset.datasets.lerobot_dataset, torchcodec.decoders" >&2
echo "$RECIPE" > "$STAMP"
echo "lerobot_venv: built $VENV in $(( $(date +%s) - t0 )) s" >&2
echo "$VENV/bin/python"
