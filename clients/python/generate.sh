#!/usr/bin/env bash
# Generates the Python modules of the annotation API and of the expert worker protocol,
# src/stagger_client/_proto/, from proto/annotation/v1/annotation.proto and
# proto/expert/v1/expert.proto with the grpcio-tools pinned in scripts/python-requirements.txt
# (its bundled protoc decides the bytes, so the same pin always gives the same files).
#
#   clients/python/generate.sh           rewrite the checked-in modules
#   clients/python/generate.sh --check   change nothing; exit 1 if they differ from what the proto gives
#
# PYTHON names the interpreter that has grpcio-tools (default: the repository's .venv/bin/python,
# made by scripts/python-env).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../.." && pwd)"
python="${PYTHON:-$root/.venv/bin/python}"
out="$here/src/stagger_client/_proto"
files=(__init__.py annotation_pb2.py annotation_pb2.pyi annotation_pb2_grpc.py
    expert_pb2.py expert_pb2.pyi expert_pb2_grpc.py)

check=0
case "${1:-}" in
    --check) check=1 ;;
    "") ;;
    *) echo "usage: $0 [--check]" >&2; exit 2 ;;
esac
if ! "$python" -c "import grpc_tools" 2>/dev/null; then
    echo "generate.sh: $python has no grpcio-tools; run scripts/python-env first" >&2
    exit 1
fi

tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
"$python" -m grpc_tools.protoc -I "$root/proto" \
    --python_out="$tmp" --pyi_out="$tmp" --grpc_python_out="$tmp" \
    annotation/v1/annotation.proto expert/v1/expert.proto
gen="$tmp/gen"
mkdir "$gen"
mv "$tmp"/annotation/v1/* "$tmp"/expert/v1/* "$gen/"

# protoc imports a module of another proto by its proto package (`from annotation.v1 import
# annotation_pb2`); in this package all the modules are siblings, so each such import is made
# relative. `rewrite FILE MODULE` does it for one import and fails if protoc's line was not there
# (a new grpcio-tools that writes it differently must not slip through).
rewrite() {
    local file="$1" module="$2"
    sed -i "s/^from ${module%_pb2}\\.v1 import $module as /from . import $module as /" "$gen/$file"
    grep -q "^from \\. import $module as " "$gen/$file" \
        || { echo "generate.sh: the import of $module in $file was not found" >&2; exit 1; }
}
rewrite annotation_pb2_grpc.py annotation_pb2
rewrite expert_pb2.py annotation_pb2
rewrite expert_pb2.pyi annotation_pb2
rewrite expert_pb2_grpc.py expert_pb2
if grep -n '^from [a-z]*\.v1 import\|^import [a-z]*\.v1' "$gen"/*.py "$gen"/*.pyi >&2; then
    echo "generate.sh: a generated module still imports by proto path (above)" >&2
    exit 1
fi
cat > "$gen/__init__.py" <<'PY'
"""Generated from proto/annotation/v1/annotation.proto and proto/expert/v1/expert.proto by
clients/python/generate.sh: do not edit.

``annotation_pb2`` holds the messages of the annotation API, ``annotation_pb2_grpc`` the
``AnnotationStub`` and ``AdminStub`` clients (and the servicer bases). ``expert_pb2`` and
``expert_pb2_grpc`` are the expert worker protocol: its messages, the ``ExpertWorkerStub`` client
and the ``ExpertWorkerServicer`` base a worker implements.
"""
PY

if [ "$check" = 1 ]; then
    stale=()
    for f in "${files[@]}"; do
        cmp -s "$gen/$f" "$out/$f" || stale+=("$f")
    done
    if [ "${#stale[@]}" -gt 0 ]; then
        echo "generate.sh: stale stubs in ${out#"$root/"}: ${stale[*]} (run clients/python/generate.sh)" >&2
        for f in "${stale[@]}"; do
            diff -u "$out/$f" "$gen/$f" >&2 || true
        done
        exit 1
    fi
    echo "generate.sh: the stubs are current" >&2
else
    mkdir -p "$out"
    for f in "${files[@]}"; do
        cp "$gen/$f" "$out/$f"
    done
    echo "generate.sh: wrote ${files[*]} in ${out#"$root/"}" >&2
fi
