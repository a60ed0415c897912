"""The numpy peer of the inference bench: the same expert network (read from its safetensors file),
float32, tanh hidden layers, VecNormalize input standardisation, on one core (OpenBLAS with one
thread, this process pinned to one CPU). Prints one JSON object: states/s per batch size."""
import json
import os
import struct
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
import numpy as np  # noqa: E402

os.sched_setaffinity(0, {int(os.environ.get("INFERENCE_BENCH_CPU", "0"))})


def load(path):
    raw = open(path, "rb").read()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8 : 8 + n])
    meta = header.pop("__metadata__", {})
    data = raw[8 + n :]
    tensors = {}
    for name, t in header.items():
        a, b = t["data_offsets"]
        tensors[name] = np.frombuffer(data[a:b], dtype=np.float32).reshape(t["shape"]).copy()
    return tensors, meta


def network(path):
    t, meta = load(path)
    layers = []
    for i in range(int(meta["num_layers"])):
        layers.append((np.ascontiguousarray(t[f"layers.{i}.weight"].T), t[f"layers.{i}.bias"]))
    norm = None
    if meta.get("obs_norm") == "true":
        eps = np.float32(float(meta.get("obs_norm_epsilon", "1e-8")))
        std = np.sqrt(t["obs_norm.var"] + eps).astype(np.float32)
        norm = (t["obs_norm.mean"], std, np.float32(float(meta.get("clip_obs", "10"))))
    return layers, norm


def forward(layers, norm, x):
    if norm is not None:
        mean, std, clip = norm
        x = np.clip((x - mean) / std, -clip, clip)
    for w, b in layers[:-1]:
        x = np.tanh(x @ w + b)
    w, b = layers[-1]
    return x @ w + b


def main():
    path, batches = sys.argv[1], [int(b) for b in sys.argv[2].split(",")]
    layers, norm = network(path)
    rng = np.random.default_rng(0)
    out = {}
    for batch in batches:
        x = rng.standard_normal((batch, layers[0][0].shape[0])).astype(np.float32)
        forward(layers, norm, x)
        iters, elapsed = 1, 0.0
        while elapsed < 0.3:
            iters *= 2
            t0 = time.perf_counter()
            for _ in range(iters):
                forward(layers, norm, x)
            elapsed = time.perf_counter() - t0
        out[str(batch)] = batch * iters / elapsed
    print(json.dumps(out))


main()
