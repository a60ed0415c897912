"""The repository's trained experts (``core/experts/*.safetensors``, format ``sb2-mlp-actor/v1``) in
numpy, acting as the annotation server's built-in experts do.

An expert file is an MLP actor exported from rl-baselines-zoo: optional VecNormalize observation
statistics, tanh hidden layers, and a categorical (logits) or Gaussian (mean) head. This module
reads it with nothing but ``json`` and numpy and computes what the server's Rust loader computes,
operation for operation, so that an expert served by a Python worker labels states as the built-in
one does:

- observations are normalised as ``clip((o - mean) / sqrt(var + epsilon), -clip_obs, clip_obs)``
  in float32 when the file has statistics (``obs_norm = true``);
- each dense layer sums ``bias + x_0 w_0 + x_1 w_1 + ...`` in input order with fused
  multiply-adds, each correctly rounded to float32 (emulated exactly in float64, see
  :func:`_fma`), as the server's kernel does;
- hidden layers go through the same rational ``tanh`` approximation (:func:`fast_tanh`);
- the deterministic action is the first index of the largest logit, or the mean clipped to the
  action bounds.

The network's input is the policy input: for the experts trained with the zoo's time feature
(``time_feature = true``) the observation already ends with ``1 - t / time_feature_max_steps``, as
the server's environments return it (their time-feature wrapper appends it), so the expert itself
appends nothing. Likewise the observation bounds of the metadata are informational: the expert
does not clip raw observations.

    from stagger_client.sb2 import Sb2Expert

    expert = Sb2Expert.load("core/experts/CartPole-v1.safetensors")
    expert.act(np.zeros((3, 4), np.float32))       # int64 actions, shape (3,)
"""

from __future__ import annotations

import json
import os
import re
import struct
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any, Literal, Mapping, Optional, Union

import numpy as np
import numpy.typing as npt

from .models import Space

#: The format string this loader accepts (the ``format`` metadata entry).
FORMAT = "sb2-mlp-actor/v1"

F32 = npt.NDArray[np.float32]


class Sb2Error(ValueError):
    """An expert file that is not a valid ``sb2-mlp-actor/v1`` safetensors file."""


# --- Reading safetensors --------------------------------------------------------------------------


def read_safetensors(data: bytes) -> tuple[dict[str, F32], dict[str, str]]:
    """The float32 tensors and the ``__metadata__`` of a safetensors file.

    The layout: an 8-byte little-endian header length ``n``, ``n`` bytes of JSON naming each
    tensor's ``dtype``, ``shape`` and ``data_offsets`` (relative to the end of the header), then the
    raw little-endian row-major bytes. Only ``F32`` tensors are read (the format has no other).
    """
    if len(data) < 8:
        raise Sb2Error("not a safetensors file: shorter than its 8-byte header length")
    (n,) = struct.unpack("<Q", data[:8])
    if n > len(data) - 8:
        raise Sb2Error(f"not a safetensors file: a header of {n} bytes in a file of {len(data)}")
    try:
        header = json.loads(data[8 : 8 + n].decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as e:
        raise Sb2Error(f"not a safetensors file: its header is not JSON ({e})") from None
    if not isinstance(header, dict):
        raise Sb2Error("not a safetensors file: its header is not a JSON object")
    raw_meta = header.pop("__metadata__", None) or {}
    if not isinstance(raw_meta, dict) or not all(isinstance(v, str) for v in raw_meta.values()):
        raise Sb2Error("not a safetensors file: __metadata__ must map strings to strings")
    body = memoryview(data)[8 + n :]
    tensors: dict[str, F32] = {}
    for name, info in header.items():
        try:
            dtype, shape, (begin, end) = info["dtype"], list(info["shape"]), info["data_offsets"]
        except (KeyError, TypeError, ValueError):
            raise Sb2Error(f"not a safetensors file: bad header entry for tensor `{name}`") from None
        if dtype != "F32":
            raise Sb2Error(f"tensor `{name}`: dtype {dtype}, expected F32")
        count = 1
        for d in shape:
            if not isinstance(d, int) or isinstance(d, bool) or d < 0:
                raise Sb2Error(f"tensor `{name}`: bad shape {shape}")
            count *= d
        if not (isinstance(begin, int) and isinstance(end, int) and 0 <= begin <= end <= len(body)):
            raise Sb2Error(f"tensor `{name}`: data offsets {[begin, end]} outside the file")
        if end - begin != 4 * count:
            raise Sb2Error(f"tensor `{name}`: {end - begin} bytes for shape {shape}")
        # Copied out of the file's bytes: the data need not be 4-byte aligned.
        tensors[name] = np.frombuffer(body[begin:end], dtype="<f4").astype(np.float32).reshape(shape)
    return tensors, dict(raw_meta)


# --- Parsing the metadata as the Rust loader does --------------------------------------------------

_DECIMAL = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?")
_INTEGER = re.compile(r"\+?\d+")


def parse_f32(text: str) -> np.float32:
    """A number as Rust's ``str::parse::<f32>`` reads it: the decimal rounded once, to the nearest
    float32 (ties to even). Going through a Python float would round twice, which differs for the
    rare decimals next to a float32 midpoint."""
    t = text.strip()
    if t.lstrip("+-").lower() in ("inf", "infinity", "nan"):
        return np.float32(float(t))
    if not _DECIMAL.fullmatch(t):
        raise ValueError(f"invalid float literal {text!r}")
    exact = Fraction(t)
    guess = np.float32(float(exact))
    if not np.isfinite(guess):
        return guess
    candidates = [guess, np.nextafter(guess, np.float32(np.inf)), np.nextafter(guess, np.float32(-np.inf))]

    def key(c: np.float32) -> tuple[Fraction, int]:
        distance = abs(Fraction(float(c)) - exact) if np.isfinite(c) else Fraction(2) ** 200
        return distance, int(c.view(np.uint32)) & 1

    return min(candidates, key=key)


def _meta(m: Mapping[str, str], key: str) -> str:
    if key not in m:
        raise Sb2Error(f"metadata key `{key}` is missing")
    return m[key]


def _bad(key: str, value: object, reason: str) -> Sb2Error:
    return Sb2Error(f"metadata key `{key}` has a bad value `{value}`: {reason}")


def _int(m: Mapping[str, str], key: str) -> int:
    v = _meta(m, key)
    if not _INTEGER.fullmatch(v.strip()):
        raise _bad(key, v, "expected a non-negative integer")
    return int(v.strip())


def _float(m: Mapping[str, str], key: str) -> np.float32:
    v = _meta(m, key)
    try:
        return parse_f32(v)
    except ValueError as e:
        raise _bad(key, v, str(e)) from None


def _bool(m: Mapping[str, str], key: str) -> bool:
    v = _meta(m, key)
    if v not in ("true", "false"):
        raise _bad(key, v, "expected `true` or `false`")
    return v == "true"


def _json(m: Mapping[str, str], key: str) -> Any:
    v = _meta(m, key)
    try:
        return json.loads(v)
    except ValueError as e:
        raise _bad(key, v, str(e)) from None


def _numbers(m: Mapping[str, str], key: str, *, null: Optional[float] = None) -> F32:
    """A JSON list of numbers as float32 (JSON numbers are read as float64 and then narrowed, as
    serde does); ``null`` entries become ``null`` when it is given, and are refused otherwise."""
    v = _json(m, key)
    ok = isinstance(v, list) and all(
        (isinstance(x, (int, float)) and not isinstance(x, bool)) or (x is None and null is not None)
        for x in v
    )
    if not ok:
        raise _bad(key, _meta(m, key), "expected a JSON list of numbers" + (" or null" if null is not None else ""))
    with np.errstate(over="ignore"):
        return np.array([null if x is None else float(x) for x in v], dtype=np.float64).astype(np.float32)


# --- The forward pass ------------------------------------------------------------------------------


def _fma(a: F32, b: F32, c: F32) -> F32:
    """``a * b + c`` rounded once to float32, elementwise (broadcasting), as ``f32::mul_add``.

    The product of two float32 values is exact in float64; the sum with ``c`` is rounded to float64
    and its rounding error recovered exactly (Knuth's two-sum). Rounding that float64 result to odd
    (moving an inexact even result one unit towards the error) and then to float32 gives the
    correctly rounded sum, since float64 has more than two bits beyond float32's precision (Boldo
    and Melquiond's round-to-odd): rounding straight from float64 could round twice.
    """
    p = a.astype(np.float64) * b.astype(np.float64)
    q = np.broadcast_to(c.astype(np.float64), np.broadcast_shapes(p.shape, c.shape))
    s = p + q
    z = s - p
    err = (p - (s - z)) + (q - z)
    bits = s.view(np.int64)
    inexact_even = (err != 0) & ((bits & 1) == 0) & np.isfinite(s)
    # A larger magnitude is the next bit pattern up for either sign.
    step = np.where((err > 0) == (s > 0), 1, -1)
    odd = np.where(inexact_even, bits + step, bits).view(np.float64)
    result: F32 = odd.astype(np.float32)
    return result


# The approximation's constants, read from the same decimal literals as the server's.
_TANH_CLAMP = parse_f32("7.905311")
_TANH_TINY = parse_f32("4e-4")
#: Numerator coefficients of odd powers, from x^13 down to x^1.
_TANH_P = [parse_f32(v) for v in (
    "-2.7607685e-16", "2.000188e-13", "-8.604672e-11", "5.122297e-8", "1.4857224e-5", "6.3726193e-4",
    "4.8935246e-3",
)]
#: Denominator coefficients of even powers, from x^6 down to x^0.
_TANH_Q = [parse_f32(v) for v in ("1.1982584e-6", "1.1853471e-4", "2.2684346e-3", "4.893525e-3")]


def fast_tanh(x: F32) -> F32:
    """``tanh`` as the server computes it for its experts: the clamped rational minimax
    approximation Eigen uses for float32 (a few ulp from the exact value), every step rounded to
    float32 in the same order, so its results are the same bits."""
    x = np.asarray(x, dtype=np.float32)
    c = np.clip(x, -_TANH_CLAMP, _TANH_CLAMP)
    x2 = c * c
    p = np.full_like(x2, _TANH_P[0])
    for a in _TANH_P[1:]:
        p = p * x2 + a
    p = p * c
    q = np.full_like(x2, _TANH_Q[0])
    for b in _TANH_Q[1:]:
        q = q * x2 + b
    result: F32 = np.where(np.abs(x) < _TANH_TINY, x, p / q)
    return result


def dense(x: F32, weight: F32, bias: F32) -> F32:
    """``bias[o] + sum_i x[b, i] * weight[o, i]`` for a batch ``x`` of shape ``(batch, in)`` and a
    weight of shape ``(out, in)``, each output summed in input order with fused multiply-adds."""
    acc: F32 = np.broadcast_to(bias, (x.shape[0], bias.shape[0])).astype(np.float32)
    for i in range(x.shape[1]):
        acc = _fma(x[:, i : i + 1], weight[np.newaxis, :, i], acc)
    return acc


@dataclass(frozen=True)
class ObsNorm:
    """VecNormalize's statistics: ``clip((o - mean) / sqrt(var + epsilon), -clip, clip)``."""

    mean: F32 = field(repr=False)
    var: F32 = field(repr=False)
    epsilon: np.float32
    clip: np.float32

    @property
    def std(self) -> F32:
        """``sqrt(var + epsilon)`` in float32 (epsilon inside the root: some variances are ~5e-11)."""
        std: F32 = np.sqrt(self.var + self.epsilon)
        return std

    def apply(self, obs: F32) -> F32:
        normalised: F32 = np.clip((obs - self.mean) / self.std, -self.clip, self.clip)
        return normalised


# --- The expert ------------------------------------------------------------------------------------


class Sb2Expert:
    """A trained MLP actor of an ``sb2-mlp-actor/v1`` file. Load it with :meth:`load` or
    :meth:`from_bytes`; call it (or :meth:`act`) on a batch of policy inputs.

    Attributes:
        metadata: the file's ``__metadata__`` (every value a string, as stored).
        head: ``"categorical"`` (logits; argmax) or ``"gaussian"`` (mean; clipped to the bounds).
        layers: the dense layers, first to last, as ``(weight (out, in), bias (out,))`` float32.
        obs_norm: the observation normalisation, or ``None``.
        log_std: the Gaussian head's state-independent log standard deviation, or ``None``.
        time_feature_max_steps: ``T`` when the input ends with the time feature ``1 - t / T``.
        observation_space: a box of ``obs_dim`` (time feature included), bounds from
            ``obs_low``/``obs_high`` with ``null`` unbounded.
        action_space: ``Discrete(num_actions)`` or the box ``action_low``..``action_high``.
    """

    def __init__(
        self,
        *,
        metadata: Mapping[str, str],
        head: Literal["categorical", "gaussian"],
        layers: tuple[tuple[F32, F32], ...],
        obs_norm: Optional[ObsNorm],
        log_std: Optional[F32],
        time_feature_max_steps: Optional[int],
        observation_space: Space,
        action_space: Space,
    ) -> None:
        self.metadata = dict(metadata)
        self.head: Literal["categorical", "gaussian"] = head
        self.layers = layers
        self.obs_norm = obs_norm
        self.log_std = log_std
        self.time_feature_max_steps = time_feature_max_steps
        self.observation_space = observation_space
        self.action_space = action_space

    @property
    def obs_dim(self) -> int:
        """Input size (time feature included)."""
        return int(self.layers[0][0].shape[1])

    @property
    def act_dim(self) -> int:
        """Output size: the number of logits, or the action dimension."""
        return int(self.layers[-1][0].shape[0])

    @property
    def description(self) -> str:
        """One line naming the agent, from the metadata."""
        m = self.metadata
        sizes = [self.obs_dim, *(int(w.shape[0]) for w, _ in self.layers)]
        return (
            f"{m.get('algo', '?')} {m.get('env_id', '?')} from rl-baselines-zoo "
            f"({'-'.join(map(str, sizes))} tanh MLP, {self.head} head, numpy)"
        )

    @staticmethod
    def load(path: Union[str, "os.PathLike[str]"]) -> "Sb2Expert":
        """Loads an expert file (:class:`Sb2Error` if it is not a valid one)."""
        with open(path, "rb") as f:
            return Sb2Expert.from_bytes(f.read())

    @staticmethod
    def from_bytes(data: bytes) -> "Sb2Expert":
        """Loads an expert from the bytes of its file, with the checks of the server's loader."""
        tensors, m = read_safetensors(data)
        if (fmt := _meta(m, "format")) != FORMAT:
            raise _bad("format", fmt, f"expected `{FORMAT}`")
        for key, want in (("activation", "tanh"), ("output_activation", "identity")):
            if (v := _meta(m, key)) != want:
                raise _bad(key, v, f"only `{want}` is supported")
        num_layers = _int(m, "num_layers")
        hidden = _json(m, "hidden_sizes")
        if not isinstance(hidden, list) or not all(
            isinstance(h, int) and not isinstance(h, bool) and h >= 0 for h in hidden
        ):
            raise _bad("hidden_sizes", _meta(m, "hidden_sizes"), "expected a JSON list of sizes")
        if num_layers == 0 or len(hidden) + 1 != num_layers:
            raise _bad("num_layers", num_layers, f"does not match hidden_sizes {hidden}")
        obs_dim, act_dim = _int(m, "obs_dim"), _int(m, "act_dim")
        if obs_dim == 0 or act_dim == 0:
            raise _bad("obs_dim", obs_dim, "dimensions must be positive")
        head = _meta(m, "head")
        if head not in ("categorical", "gaussian"):
            raise _bad("head", head, "expected `categorical` or `gaussian`")

        def tensor(name: str, shape: tuple[int, ...]) -> F32:
            if name not in tensors:
                raise Sb2Error(f"tensor `{name}` is missing")
            t = tensors[name]
            if t.shape != shape:
                raise Sb2Error(f"tensor `{name}`: shape {list(t.shape)}, expected {list(shape)}")
            return t

        sizes = [obs_dim, *hidden, act_dim]
        layers = tuple(
            (tensor(f"layers.{i}.weight", (sizes[i + 1], sizes[i])), tensor(f"layers.{i}.bias", (sizes[i + 1],)))
            for i in range(num_layers)
        )

        obs_norm = None
        if _bool(m, "obs_norm"):
            obs_norm = ObsNorm(
                mean=tensor("obs_norm.mean", (obs_dim,)),
                var=tensor("obs_norm.var", (obs_dim,)),
                epsilon=_float(m, "obs_norm_epsilon"),
                clip=_float(m, "clip_obs"),
            )
            shifted = obs_norm.var + obs_norm.epsilon
            if np.isnan(shifted).any() or (shifted <= 0).any():
                raise Sb2Error("tensor `obs_norm.var`: var + epsilon must be positive")

        time_feature_max_steps = _int(m, "time_feature_max_steps") if _bool(m, "time_feature") else None

        obs_low = _numbers(m, "obs_low", null=-np.inf)
        obs_high = _numbers(m, "obs_high", null=np.inf)
        if len(obs_low) != obs_dim or len(obs_high) != obs_dim:
            raise _bad("obs_low", len(obs_low), f"bounds must have obs_dim = {obs_dim} entries")
        # As the Rust loader, the bounds are taken as they are (not checked to be ordered).
        observation_space = Space("box", low=obs_low, high=obs_high)

        log_std = None
        if head == "categorical":
            if (kind := _meta(m, "action_space")) != "discrete":
                raise _bad("action_space", kind, "categorical heads need `discrete`")
            if (n := _int(m, "num_actions")) != act_dim:
                raise _bad("num_actions", n, f"must equal act_dim = {act_dim}")
            action_space = Space.discrete(n)
        else:
            if (kind := _meta(m, "action_space")) != "box":
                raise _bad("action_space", kind, "gaussian heads need `box`")
            low, high = _numbers(m, "action_low"), _numbers(m, "action_high")
            if len(low) != act_dim or len(high) != act_dim:
                raise _bad("action_low", len(low), f"must have act_dim = {act_dim} entries")
            if np.isnan(low).any() or np.isnan(high).any() or (low > high).any():
                raise _bad("action_low", low.tolist(), "low must not exceed high")
            action_space = Space.box(low, high)
            log_std = tensor("logstd", (act_dim,))

        return Sb2Expert(
            metadata=m,
            head="categorical" if head == "categorical" else "gaussian",
            layers=layers,
            obs_norm=obs_norm,
            log_std=log_std,
            time_feature_max_steps=time_feature_max_steps,
            observation_space=observation_space,
            action_space=action_space,
        )

    def _inputs(self, states: npt.ArrayLike) -> F32:
        x = np.asarray(states, dtype=np.float32)
        if x.ndim == 1:
            x = x[np.newaxis, :]
        if x.ndim != 2 or x.shape[1] != self.obs_dim:
            raise ValueError(f"states must have shape (n, {self.obs_dim}), not {np.shape(states)}")
        return x

    def forward(self, states: npt.ArrayLike) -> F32:
        """The network output (logits or Gaussian mean), float32 of shape ``(n, act_dim)``, for
        policy inputs of shape ``(n, obs_dim)`` (or one input of shape ``(obs_dim,)``)."""
        x = self._inputs(states)
        if self.obs_norm is not None:
            x = self.obs_norm.apply(x)
        last = len(self.layers) - 1
        for i, (weight, bias) in enumerate(self.layers):
            x = dense(x, weight, bias)
            if i < last:
                x = fast_tanh(x)
        return x

    def act(self, states: npt.ArrayLike) -> npt.NDArray[np.generic]:
        """The deterministic actions: int64 of shape ``(n,)`` (the first index of the largest
        logit) for a categorical head, float32 of shape ``(n, act_dim)`` (the mean clipped to the
        action bounds) for a Gaussian one."""
        y = self.forward(states)
        if self.head == "categorical":
            # Strictly greater keeps the first index on ties, and a NaN never wins, as in the server.
            best = np.zeros(y.shape[0], dtype=np.int64)
            top = y[:, 0].copy()
            for j in range(1, y.shape[1]):
                better = y[:, j] > top
                best[better] = j
                top[better] = y[better, j]
            return best
        assert self.action_space.low is not None and self.action_space.high is not None
        clipped: F32 = np.clip(y, self.action_space.low, self.action_space.high)
        return clipped

    __call__ = act
