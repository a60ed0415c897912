#!/usr/bin/env python3
"""Exports the repository's trained experts (``sb2-mlp-actor/v1`` safetensors files,
core/experts/) to ONNX models computing the same deterministic policy output, and makes the ONNX
fixtures of the server's refusal tests. Run it with the project's Python (scripts/python-env):

    .venv/bin/python scripts/export-onnx.py            rewrite core/experts/onnx/
    .venv/bin/python scripts/export-onnx.py --check    change nothing; exit 1 if a file there
                                                       differs from what this script makes
    .venv/bin/python scripts/export-onnx.py EXPERT.safetensors OUTPUT.onnx
                                                       export one expert file

An exported model has one input, ``obs``: float32 ``[batch, obs_dim]`` (``batch`` symbolic; the
policy input, time feature included where the expert has one), and one output, ``action``: float32
``[batch, k]``, the logits of a categorical head (k = number of actions; the deterministic action
is their argmax) or the mean of a Gaussian head (k = action dimension; the deterministic action is
the mean clipped to the action bounds). Inside, with standard operators of opset 17 only: the
observation normalisation when the file has one, ``Clip((obs - mean) / Sqrt(var + epsilon), -clip,
clip)``, then per layer ``Gemm`` with the file's ``[out, in]`` weight (``transB = 1``) and ``Tanh``
after each hidden layer. The weights are the file's float32 values, unchanged.

The bytes are deterministic (no timestamps, a fixed producer, every name and attribute set here),
so ``--check`` can confirm that the committed files are what the script makes.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import pathlib
import sys
from typing import Optional, Sequence

import numpy as np

try:
    import onnx
    from onnx import TensorProto, helper, numpy_helper
except ImportError:  # pragma: no cover - a message for the wrong interpreter
    sys.exit("export-onnx: onnx is missing; run this with .venv/bin/python (made by scripts/python-env)")

from stagger_client.sb2 import Sb2Expert

ROOT = pathlib.Path(__file__).resolve().parent.parent
EXPERTS = ROOT / "core" / "experts"
OUT = EXPERTS / "onnx"
#: The experts exported into core/experts/onnx/.
EXPORTED = ("CartPole-v1", "Pendulum-v0")

OPSET = 17
#: The IR version that goes with opset 17 (onnx 1.12), so that older runtimes read the files.
IR_VERSION = 8
PRODUCER = "stagger scripts/export-onnx.py"
PRODUCER_VERSION = "1"


def _model(graph: onnx.GraphProto, doc: str, metadata: dict[str, str], domains: Sequence[tuple[str, int]] = ()) -> onnx.ModelProto:
    model = helper.make_model(
        graph,
        opset_imports=[helper.make_opsetid("", OPSET), *(helper.make_opsetid(d, v) for d, v in domains)],
        producer_name=PRODUCER,
        producer_version=PRODUCER_VERSION,
        ir_version=IR_VERSION,
        doc_string=doc,
    )
    helper.set_model_props(model, dict(sorted(metadata.items())))
    return model


def _io(name: str, dim: int) -> onnx.ValueInfoProto:
    return helper.make_tensor_value_info(name, TensorProto.FLOAT, ["batch", dim])


def _const(name: str, value: np.ndarray) -> onnx.TensorProto:
    return numpy_helper.from_array(np.ascontiguousarray(value, dtype=np.float32), name)


def export_expert(source: pathlib.Path) -> bytes:
    """The ONNX model of one expert file, serialised."""
    data = source.read_bytes()
    expert = Sb2Expert.from_bytes(data)
    m = expert.metadata
    nodes: list[onnx.NodeProto] = []
    inits: list[onnx.TensorProto] = []
    x = "obs"
    if expert.obs_norm is not None:
        norm = expert.obs_norm
        inits += [
            _const("obs_norm.mean", norm.mean),
            _const("obs_norm.var", norm.var),
            _const("obs_norm.epsilon", np.float32(norm.epsilon)),
            _const("obs_norm.clip_low", np.float32(-norm.clip)),
            _const("obs_norm.clip_high", np.float32(norm.clip)),
        ]
        nodes += [
            # epsilon inside the root, as the file says: some variances are ~5e-11.
            helper.make_node("Add", ["obs_norm.var", "obs_norm.epsilon"], ["obs_norm.var_eps"], name="obs_norm.add_eps"),
            helper.make_node("Sqrt", ["obs_norm.var_eps"], ["obs_norm.std"], name="obs_norm.sqrt"),
            helper.make_node("Sub", ["obs", "obs_norm.mean"], ["obs_norm.centred"], name="obs_norm.sub"),
            helper.make_node("Div", ["obs_norm.centred", "obs_norm.std"], ["obs_norm.scaled"], name="obs_norm.div"),
            helper.make_node(
                "Clip", ["obs_norm.scaled", "obs_norm.clip_low", "obs_norm.clip_high"], ["obs_norm.out"], name="obs_norm.clip"
            ),
        ]
        x = "obs_norm.out"
    last = len(expert.layers) - 1
    for i, (weight, bias) in enumerate(expert.layers):
        inits += [_const(f"layers.{i}.weight", weight), _const(f"layers.{i}.bias", bias)]
        out = "action" if i == last else f"layers.{i}.linear"
        nodes.append(
            helper.make_node(
                "Gemm", [x, f"layers.{i}.weight", f"layers.{i}.bias"], [out], name=f"layers.{i}.gemm", transB=1
            )
        )
        if i < last:
            nodes.append(helper.make_node("Tanh", [out], [f"layers.{i}.tanh"], name=f"layers.{i}.tanh"))
            x = f"layers.{i}.tanh"

    output = "logits" if expert.head == "categorical" else "mean"
    rule = "argmax(logits)" if expert.head == "categorical" else "clip(mean, action_low, action_high)"
    name = m.get("env_id", source.stem)
    graph = helper.make_graph(
        nodes,
        name.replace("-", "_").lower() + "_expert",
        [_io("obs", expert.obs_dim)],
        [_io("action", expert.act_dim)],
        initializer=inits,
    )
    metadata = {
        "source_file": source.name,
        "source_sha256": hashlib.sha256(data).hexdigest(),
        "source_format": m["format"],
        "env_id": name,
        "algo": m.get("algo", ""),
        "head": expert.head,
        "output": output,
        "deterministic_action": rule,
        "obs_norm": "true" if expert.obs_norm is not None else "false",
        "time_feature": "true" if expert.time_feature_max_steps is not None else "false",
    }
    if expert.head == "categorical":
        metadata["num_actions"] = str(expert.act_dim)
    else:
        metadata["action_low"], metadata["action_high"] = m["action_low"], m["action_high"]
    doc = (
        f"The {m.get('algo', '')} {name} expert of rl-baselines-zoo, exported from {source.name} "
        f"(sb2-mlp-actor/v1) by scripts/export-onnx.py. Input obs: float32 [batch, {expert.obs_dim}] "
        f"policy inputs{' (time feature included)' if expert.time_feature_max_steps is not None else ''}. "
        f"Output action: float32 [batch, {expert.act_dim}], the {output}; the deterministic action is {rule}."
    )
    model = _model(graph, doc, metadata)
    onnx.checker.check_model(model, full_check=True)
    return model.SerializeToString()


def index_output(source: pathlib.Path) -> bytes:
    """The export of a categorical expert with the action index as its output instead of the
    logits: ``ArgMax`` over them (the first index on ties), int64 ``[batch]``, which is the shape of
    the actions in Stable-Baselines3's ONNX export of a discrete policy."""
    model = onnx.load_from_string(export_expert(source))
    graph = model.graph
    graph.node.append(
        helper.make_node("ArgMax", ["action"], ["action_index"], name="argmax", axis=1, keepdims=0, select_last_index=0)
    )
    del graph.output[:]
    graph.output.append(helper.make_tensor_value_info("action_index", TensorProto.INT64, ["batch"]))
    graph.name += "_index"
    model.doc_string += " This variant outputs the action index instead: action_index, int64 [batch]."
    props = {p.key: p.value for p in model.metadata_props}
    props["output"] = "action index (argmax of the logits)"
    del model.metadata_props[:]
    helper.set_model_props(model, dict(sorted(props.items())))
    onnx.checker.check_model(model, full_check=True)
    return model.SerializeToString()


def unknown_op() -> bytes:
    """A valid model with CartPole's interface whose one node is an operator of a custom domain no
    runtime implements: a server must refuse to load it, saying so."""
    graph = helper.make_graph(
        [helper.make_node("NoSuchOp", ["obs"], ["action"], name="no_such_op", domain="stagger.test")],
        "unknown_op",
        [_io("obs", 4)],
        [_io("action", 2)],
    )
    model = _model(
        graph,
        "Test fixture made by scripts/export-onnx.py: obs [batch, 4] -> action [batch, 2] through the "
        "operator NoSuchOp of the domain stagger.test, which no runtime knows.",
        {"fixture": "unknown-op"},
        domains=[("stagger.test", 1)],
    )
    onnx.checker.check_model(model)
    return model.SerializeToString()


def wrong_obs_dim() -> bytes:
    """A valid, runnable model of the wrong interface for CartPole (3 observations, not 4)."""
    weight = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], dtype=np.float32)
    graph = helper.make_graph(
        [helper.make_node("Gemm", ["obs", "weight", "bias"], ["action"], name="gemm", transB=1)],
        "wrong_obs_dim",
        [_io("obs", 3)],
        [_io("action", 2)],
        initializer=[_const("weight", weight), _const("bias", np.zeros(2, np.float32))],
    )
    model = _model(
        graph,
        "Test fixture made by scripts/export-onnx.py: a linear model obs [batch, 3] -> action [batch, 2], "
        "one observation short of CartPole's 4.",
        {"fixture": "wrong-obs-dim"},
    )
    onnx.checker.check_model(model, full_check=True)
    return model.SerializeToString()


def committed() -> dict[pathlib.Path, bytes]:
    """Every file of core/experts/onnx/ this script makes, with its bytes."""
    files = {OUT / f"{name}.onnx": export_expert(EXPERTS / f"{name}.safetensors") for name in EXPORTED}
    files[OUT / "CartPole-v1-index.onnx"] = index_output(EXPERTS / "CartPole-v1.safetensors")
    files[OUT / "fixtures" / "unknown-op.onnx"] = unknown_op()
    files[OUT / "fixtures" / "wrong-obs-dim.onnx"] = wrong_obs_dim()
    return files


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(
        prog="scripts/export-onnx.py",
        description=__doc__.split("\n\n")[0].replace("\n", " "),
        epilog="Without arguments it rewrites core/experts/onnx/ (see its README.md).",
    )
    p.add_argument("--check", action="store_true", help="change nothing; exit 1 if a committed file is stale")
    p.add_argument("expert", nargs="?", type=pathlib.Path, help="one expert file to export (.safetensors)")
    p.add_argument("output", nargs="?", type=pathlib.Path, help="where to write its model (.onnx)")
    args = p.parse_args(argv)
    if (args.expert is None) != (args.output is None) or (args.expert is not None and args.check):
        p.error("give EXPERT and OUTPUT together, or neither (and --check only without them)")
    if args.expert is not None:
        args.output.write_bytes(export_expert(args.expert))
        print(f"export-onnx: wrote {args.output}", file=sys.stderr)
        return 0

    files = committed()
    if args.check:
        stale = [f for f, data in files.items() if not f.is_file() or f.read_bytes() != data]
        if stale:
            names = " ".join(str(f.relative_to(ROOT)) for f in stale)
            print(f"export-onnx: stale or missing: {names} (run scripts/export-onnx.py)", file=sys.stderr)
            return 1
        print(f"export-onnx: the {len(files)} files of core/experts/onnx are current", file=sys.stderr)
        return 0
    for f, data in files.items():
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_bytes(data)
    print(f"export-onnx: wrote {len(files)} files in core/experts/onnx", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
