"""The ONNX exports of the trained experts (``scripts/export-onnx.py``, ``core/experts/onnx/``),
run by onnx's reference evaluator: they compute the experts' outputs on the published test
vectors, have the documented interface, and the committed files are what the script makes. These
need no server."""

from __future__ import annotations

import importlib.util
import json
import pathlib
import shutil
import subprocess
import sys
from types import ModuleType
from typing import Any

import numpy as np
import numpy.typing as npt
import onnx
import pytest
from onnx.reference import ReferenceEvaluator

from stagger_client.sb2 import Sb2Expert

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parents[2]
EXPERTS = ROOT / "core" / "experts"
ONNX = EXPERTS / "onnx"
SCRIPT = ROOT / "scripts" / "export-onnx.py"
VECTORS: dict[str, Any] = json.loads((EXPERTS / "test_vectors.json").read_text())["experts"]
#: Every operator an exported expert may use.
STANDARD_OPS = {"Add", "Sqrt", "Sub", "Div", "Clip", "Gemm", "Tanh"}


@pytest.fixture(scope="module")
def export() -> ModuleType:
    """The export script as a module (its file name is not an identifier)."""
    spec = importlib.util.spec_from_file_location("export_onnx", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def vectors(name: str) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32], list[Any]]:
    records = VECTORS[name]["records"]
    x = np.array([r["x"] for r in records], dtype=np.float32)
    y = np.array([r["y"] for r in records], dtype=np.float32)
    return x, y, [r["action"] for r in records]


def run(model: onnx.ModelProto, x: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    (out,) = ReferenceEvaluator(model).run(None, {"obs": x})
    result: npt.NDArray[np.float32] = np.asarray(out)
    return result


def check_actions(model: onnx.ModelProto, name: str) -> None:
    """The model's output on the test vectors is their y, and its deterministic action theirs."""
    x, y, actions = vectors(name)
    out = run(model, x)
    assert out.dtype == np.float32 and out.shape == y.shape
    np.testing.assert_allclose(out, y, rtol=0, atol=1e-5)
    meta = {p.key: p.value for p in model.metadata_props}
    if meta["head"] == "categorical":
        assert np.argmax(out, axis=1).tolist() == actions
    else:
        low, high = json.loads(meta["action_low"]), json.loads(meta["action_high"])
        np.testing.assert_allclose(np.clip(out, low, high), np.array(actions, np.float32), rtol=0, atol=1e-5)
    # The batch dimension is free: one state at a time gives the batch's rows (up to the
    # evaluator's matrix products, which round differently by batch size).
    np.testing.assert_allclose(np.concatenate([run(model, row[np.newaxis]) for row in x]), out, rtol=1e-6, atol=1e-6)


def dims(value: onnx.ValueInfoProto) -> list[Any]:
    t = value.type.tensor_type
    assert t.elem_type == onnx.TensorProto.FLOAT
    return [d.dim_param or d.dim_value for d in t.shape.dim]


@pytest.mark.parametrize(("name", "obs_dim", "k"), [("CartPole-v1", 4, 2), ("Pendulum-v0", 3, 1)])
def test_the_committed_models_compute_the_test_vectors(name: str, obs_dim: int, k: int) -> None:
    model = onnx.load(str(ONNX / f"{name}.onnx"))
    onnx.checker.check_model(model, full_check=True)
    assert [(o.domain, o.version) for o in model.opset_import] == [("", 17)] and model.ir_version == 8
    (inp,), (out,) = model.graph.input, model.graph.output
    assert (inp.name, dims(inp)) == ("obs", ["batch", obs_dim])
    assert (out.name, dims(out)) == ("action", ["batch", k])
    assert {n.op_type for n in model.graph.node} == {"Gemm", "Tanh"}  # neither has normalisation
    check_actions(model, name)


@pytest.mark.parametrize("name", sorted(VECTORS))
def test_every_expert_exports_to_a_model_computing_its_test_vectors(name: str, export: ModuleType) -> None:
    source = EXPERTS / VECTORS[name]["file"]
    data = export.export_expert(source)
    assert data == export.export_expert(source)  # the same bytes every time
    model = onnx.load_from_string(data)
    ops = {n.op_type for n in model.graph.node}
    assert ops <= STANDARD_OPS and all(n.domain == "" for n in model.graph.node)
    has_norm = Sb2Expert.load(source).obs_norm is not None
    assert ({"Sub", "Div", "Sqrt", "Clip"} <= ops) == has_norm
    check_actions(model, name)


def test_the_fixtures_are_valid_models_of_the_wrong_kind() -> None:
    unknown = onnx.load(str(ONNX / "fixtures" / "unknown-op.onnx"))
    onnx.checker.check_model(unknown)
    assert [(n.domain, n.op_type) for n in unknown.graph.node] == [("stagger.test", "NoSuchOp")]
    assert dims(unknown.graph.input[0]) == ["batch", 4]
    with pytest.raises(NotImplementedError, match="NoSuchOp"):
        ReferenceEvaluator(unknown)
    narrow = onnx.load(str(ONNX / "fixtures" / "wrong-obs-dim.onnx"))
    onnx.checker.check_model(narrow, full_check=True)
    assert dims(narrow.graph.input[0]) == ["batch", 3] and dims(narrow.graph.output[0]) == ["batch", 2]
    assert run(narrow, np.ones((2, 3), np.float32)).shape == (2, 2)


def test_the_committed_files_are_what_the_script_makes() -> None:
    r = subprocess.run([sys.executable, str(SCRIPT), "--check"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, f"{r.stdout}\n{r.stderr}"
    assert "current" in r.stderr


def test_the_check_notices_a_changed_or_missing_file(
    tmp_path: pathlib.Path, export: ModuleType, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The script pointed at a copy of core/experts/onnx/, so the checkout is left alone.
    copy = tmp_path / "core" / "experts" / "onnx"
    shutil.copytree(ONNX, copy)
    monkeypatch.setattr(export, "ROOT", tmp_path)
    monkeypatch.setattr(export, "OUT", copy)
    assert export.main(["--check"]) == 0
    data = bytearray((copy / "Pendulum-v0.onnx").read_bytes())
    data[-1] ^= 1
    (copy / "Pendulum-v0.onnx").write_bytes(bytes(data))
    (copy / "fixtures" / "unknown-op.onnx").unlink()
    assert export.main(["--check"]) == 1
    assert export.main([]) == 0 and export.main(["--check"]) == 0
    assert (copy / "Pendulum-v0.onnx").read_bytes() == (ONNX / "Pendulum-v0.onnx").read_bytes()
