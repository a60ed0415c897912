#!/usr/bin/env bash
# Generates the Python modules of the annotation API, src/stagger_client/_proto/, from
# proto/annotation/v1/annotation.proto with the grpcio-tools pinned in scripts/python-requirements.txt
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
files=(__init__.py annotation_pb2.py annotation_pb2.pyi annotation_pb2_grpc.py)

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
    annotation/v1/annotation.proto
gen="$tmp/annotation/v1"
# protoc imports the messages by their proto path (annotation.v1); in this package they are a sibling.
sed -i 's/^from annotation\.v1 import annotation_pb2 as /from . import annotation_pb2 as /' \
    "$gen/annotation_pb2_grpc.py"
grep -q '^from \. import annotation_pb2 as ' "$gen/annotation_pb2_grpc.py" \
    || { echo "generate.sh: the gRPC module's import of the messages was not found" >&2; exit 1; }
cat > "$gen/__init__.py" <<'PY'
"""Generated from proto/annotation/v1/annotation.proto by clients/python/generate.sh: do not edit.

``annotation_pb2`` holds the messages, ``annotation_pb2_grpc`` the ``AnnotationStub`` and
``AdminStub`` clients (and the servicer bases).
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
