# Sourced by scripts/bench-vs-ultralytics and scripts/profile-vs-ultralytics: installs torch and
# Ultralytics from PyPI into the project cache on first use (about 6 GB: PyPI's torch wheel
# brings its CUDA libraries; never a system install), finds or builds the gazegate binary, and
# writes the synthetic dataset both sides train on into $work (removed on exit).
# Sets: DIR (the Python packages), GAZEGATE, work, IMAGES, THREADS, PYTHON.
THREADS=${THREADS:-2}
IMAGES=${IMAGES:-200}
TORCH_VERSION=2.16.0
ULTRALYTICS_VERSION=8.4.190
PYTHON=${PYTHON:-python3}
CACHE=${GAZEGATE_CACHE:-${XDG_CACHE_HOME:+$XDG_CACHE_HOME/gazegate}}
CACHE=${CACHE:-$HOME/.cache/gazegate}
DIR="$CACHE/python-ultralytics/$ULTRALYTICS_VERSION-torch$TORCH_VERSION"

if [ ! -d "$DIR/ultralytics" ] || [ ! -d "$DIR/torch" ]; then
    echo "installing torch $TORCH_VERSION and ultralytics $ULTRALYTICS_VERSION into $DIR" >&2
    mkdir -p "$(dirname "$DIR")"
    tmp="$DIR.partial.$$"
    rm -rf "$tmp"
    "$PYTHON" -m pip install --quiet --disable-pip-version-check --no-warn-conflicts --root-user-action=ignore \
        --only-binary=:all: --target "$tmp" "torch==$TORCH_VERSION" "ultralytics==$ULTRALYTICS_VERSION"
    rm -rf "$DIR"
    mv "$tmp" "$DIR"
fi

GAZEGATE=${GAZEGATE:-}
if [ -z "$GAZEGATE" ]; then
    cargo build --release --quiet
    GAZEGATE="${CARGO_TARGET_DIR:-target}/release/gazegate"
fi
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
"$GAZEGATE" dataset synth --out "$work/data" --images "$IMAGES" --seed 5 --imgsz 320,240 >/dev/null
# Ultralytics writes its settings and runs where it is told, not into the clone.
export YOLO_CONFIG_DIR="$work/ultralytics-config"
export GAZEGATE_VS_DATA="gazegate dataset synth --images $IMAGES --seed 5 --imgsz 320,240"
