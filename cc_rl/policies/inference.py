"""A policy network's deterministic action in a fixed-order float64 pass, the same on every x86-64 CPU.

torch runs an SB3 policy in float32 with kernels chosen for the CPU it finds (AVX2, AVX-512, MKL or
oneDNN paths), so the same model on the same observation gives actions that differ in the last bits
from one CPU to another; in closed loop those bits reach every float of an episode. The evaluation
therefore runs the network itself: :class:`FixedOrderPolicy` copies the weights of the deterministic
path of an SB3 MLP policy (float32 values, exact in float64) into one compiled kernel that evaluates
every layer as ``sum_k w[o, k] * x[k]`` in order of ``k``, then ``+ b[o]``, in float64, with numba's
fastmath off (no reassociation, no fused multiply-add), then applies the head as SB3's ``predict``
does. ``tests/test_inference.py`` holds it to SB3's own ``predict`` within float32 rounding.

Supported (what ``train.py`` saves): PPO and PPO-Lagrangian ``MlpPolicy`` (``action_net`` of the
policy branch; actions clipped to the action space), SAC (``tanh`` of ``mu``, unscaled to the
action space) and TD3 (``mu``, unscaled), with ``Flatten`` features and MLPs of ``Linear``, ``Tanh``
and ``ReLU`` layers; ``tanh`` is glibc's, written out (:mod:`cc_rl._nb.fdlibm`: the floats of glibc's FMA build, a
layer in SIMD lanes, the same bits on every CPU). :func:`supports` says whether a model qualifies; anything else (images,
recurrent policies, other activations, gSDE with squashing) is refused with the reason.
"""

from __future__ import annotations

from typing import Any, List, Optional, Tuple

import numpy as np

from cc_rl._nb.alloc import empty
from cc_rl._nb.fdlibm import tanh
from cc_rl._nb.jit import jit_kernel_py

#: Activation codes of the layer table.
IDENTITY, TANH, RELU = 0, 1, 2
#: Heads: what follows the network as in SB3's predict: clip to the bounds, or unscale from [-1, 1].
HEAD_CLIP, HEAD_UNSCALE = 0, 1


@jit_kernel_py
def _layers_pass(a, b, weights, table):
    """The layers of ``table`` on the input in ``a`` (float64, length >= d_in), with ``b`` as the other
    buffer (both of the widest layer's length): returns the one of the two that holds the outputs.

    Each output is ``((0 + w[o, 0] x[0]) + w[o, 1] x[1]) + ...`` in order of ``k``, then ``+ b[o]``:
    the loops run over ``k`` outside and over the outputs inside, so the compiler may compute several
    outputs at once (SIMD lanes across ``o``) without reordering any output's sum; four inputs are
    added per pass over the outputs (fewer loads and stores of the sums, the same additions in the
    same order)."""
    for layer in range(table.shape[0]):
        din, dout, act, wo, bo = table[layer, 0], table[layer, 1], table[layer, 2], table[layer, 3], table[layer, 4]
        for o in range(dout):
            b[o] = 0.0
        k = 0
        while k + 4 <= din:
            a0, a1, a2, a3 = a[k], a[k + 1], a[k + 2], a[k + 3]
            c0 = weights[wo + k * dout : wo + (k + 1) * dout]
            c1 = weights[wo + (k + 1) * dout : wo + (k + 2) * dout]
            c2 = weights[wo + (k + 2) * dout : wo + (k + 3) * dout]
            c3 = weights[wo + (k + 3) * dout : wo + (k + 4) * dout]
            for o in range(dout):
                b[o] = (((b[o] + np.float64(c0[o]) * a0) + np.float64(c1[o]) * a1) + np.float64(c2[o]) * a2) + np.float64(c3[o]) * a3
            k += 4
        while k < din:
            ak = a[k]
            col = weights[wo + k * dout : wo + (k + 1) * dout]
            for o in range(dout):
                b[o] += np.float64(col[o]) * ak
            k += 1
        for o in range(dout):
            b[o] = b[o] + np.float64(weights[bo + o])
        if act == TANH:  # libm's floats (FMA build), the whole layer in SIMD lanes: see cc_rl._nb.fdlibm
            for o in range(dout):
                b[o] = tanh(b[o])
        elif act == RELU:
            for o in range(dout):
                b[o] = max(b[o], 0.0)
        a, b = b, a
    return a


@jit_kernel_py
def mlp_forward(x, weights, table, width, out):
    """Rows ``x`` (n, d_in) float64 through the layers of ``table`` (L, 5): ``(d_in, d_out, activation,
    weight offset, bias offset)`` into ``weights`` (column-major blocks: the weight of input ``k`` to
    output ``o`` at ``offset + k * d_out + o``); writes ``out`` (n, d_out of the last layer).
    ``width``: the widest layer. The order of every sum: :func:`_layers_pass`."""
    a, b = empty(width), empty(width)
    for i in range(x.shape[0]):
        for k in range(x.shape[1]):
            a[k] = x[i, k]
        last = _layers_pass(a, b, weights, table)
        for j in range(out.shape[1]):
            out[i, j] = last[j]


@jit_kernel_py
def mlp_action(obs, weights, table, width, head, low, high, out):
    """One float32 observation ``obs`` (d_in,) to its float32 action ``out`` (d_out,): the pass of
    :func:`mlp_forward`, then the head in float32 as :meth:`FixedOrderPolicy.predict` applies it to a
    batch (the same IEEE operations: clip to ``[low, high]``, or unscale from [-1, 1])."""
    a, b = empty(width), empty(width)
    for k in range(obs.shape[0]):
        a[k] = obs[k]  # float32 to float64: exact
    last = _layers_pass(a, b, weights, table)
    for j in range(out.shape[0]):
        v = np.float32(last[j])
        if head == HEAD_CLIP:
            v = min(max(v, low[j]), high[j])
        else:
            v = low[j] + np.float32(0.5) * (v + np.float32(1.0)) * (high[j] - low[j])
        out[j] = v


def _layers(seq: Any) -> List[Tuple[np.ndarray, np.ndarray, int]]:
    """``(W, b, activation)`` of an ``nn.Sequential`` of Linear / Tanh / ReLU (activation after its Linear)."""
    from torch import nn

    out: List[Tuple[np.ndarray, np.ndarray, int]] = []
    for m in seq if isinstance(seq, nn.Sequential) else [seq]:
        if isinstance(m, nn.Linear):
            bias = m.bias.detach().numpy() if m.bias is not None else np.zeros(m.out_features, dtype=np.float32)
            out.append((m.weight.detach().numpy().astype(np.float64), bias.astype(np.float64), IDENTITY))
        elif isinstance(m, (nn.Tanh, nn.ReLU)) and out and out[-1][2] == IDENTITY:
            out[-1] = (out[-1][0], out[-1][1], TANH if isinstance(m, nn.Tanh) else RELU)
        elif isinstance(m, nn.Identity):
            continue
        else:
            raise ValueError(f"layer {type(m).__name__} is not supported by the fixed-order pass (Linear, Tanh, ReLU only)")
    return out


def _plan(model: Any) -> Tuple[List[Tuple[np.ndarray, np.ndarray, int]], int]:
    """The layers of ``model``'s deterministic action and its head, or ValueError naming why not."""
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.common.torch_layers import FlattenExtractor
    from stable_baselines3.sac.policies import SACPolicy
    from stable_baselines3.td3.policies import TD3Policy

    policy = getattr(model, "policy", None)
    space = getattr(model, "action_space", None)
    if space is None or getattr(space, "shape", None) is None or len(space.shape) != 1 or not hasattr(space, "low"):
        raise ValueError("only Box action spaces are supported by the fixed-order pass")
    obs_space = getattr(model, "observation_space", None)
    if obs_space is None or len(getattr(obs_space, "shape", ()) or ()) != 1:
        raise ValueError("only flat Box observations are supported by the fixed-order pass")
    if isinstance(policy, ActorCriticPolicy):
        if hasattr(policy, "lstm_actor"):  # sb3-contrib's RecurrentActorCriticPolicy: state between steps
            raise ValueError("recurrent policies (an LSTM between the features and the heads) are not supported")
        if not isinstance(policy.pi_features_extractor, FlattenExtractor):
            raise ValueError(f"features extractor {type(policy.pi_features_extractor).__name__} is not supported (Flatten only)")
        if policy.squash_output:
            raise ValueError("squashed ActorCriticPolicy outputs (gSDE with squash_output) are not supported")
        if type(policy.mlp_extractor).__name__ != "MlpExtractor":
            raise ValueError(f"mlp extractor {type(policy.mlp_extractor).__name__} is not supported")
        return _layers(policy.mlp_extractor.policy_net) + _layers(policy.action_net), HEAD_CLIP
    if isinstance(policy, SACPolicy):
        actor = policy.actor
        if not isinstance(actor.features_extractor, FlattenExtractor) or actor.use_sde:
            raise ValueError("SAC actors with a non-flat features extractor or gSDE are not supported")
        layers = _layers(actor.latent_pi) + _layers(actor.mu)
        if layers[-1][2] != IDENTITY:
            raise ValueError("SAC actor whose mu ends in an activation is not supported")
        layers[-1] = (layers[-1][0], layers[-1][1], TANH)  # the squashed Gaussian's mode: tanh(mu)
        return layers, HEAD_UNSCALE
    if isinstance(policy, TD3Policy):
        from torch import nn

        td3_actor = policy.actor
        if not isinstance(td3_actor.features_extractor, FlattenExtractor):
            raise ValueError("TD3 actors with a non-flat features extractor are not supported")
        mods = list(td3_actor.mu) if isinstance(td3_actor.mu, nn.Sequential) else [td3_actor.mu]

        if not mods or not isinstance(mods[-1], nn.Tanh):
            raise ValueError("TD3 actor without its final Tanh is not supported")
        layers = _layers(nn.Sequential(*mods[:-1]))
        layers[-1] = (layers[-1][0], layers[-1][1], TANH)
        return layers, HEAD_UNSCALE
    raise ValueError(f"policy class {type(policy).__name__} is not supported by the fixed-order pass")


def supports(model: Any) -> Optional[str]:
    """None if :class:`FixedOrderPolicy` can run ``model``, else the reason it cannot."""
    try:
        _plan(model)
    except ValueError as e:
        return str(e)
    return None


class FixedOrderPolicy:
    """``predict`` of an SB3 model's deterministic action, computed by :func:`mlp_forward` (module doc).

    Takes one observation ``(obs_dim,)`` or a batch ``(n, obs_dim)`` and returns float32 actions of the
    same batch shape, as SB3's ``predict(obs, deterministic=True)``. Stochastic actions are not
    offered: ``deterministic=False`` raises."""

    def __init__(self, model: Any) -> None:
        layers, head = _plan(model)
        self.observation_space, self.action_space = model.observation_space, model.action_space
        self.obs_dim = int(model.observation_space.shape[0])
        if layers[0][0].shape[1] != self.obs_dim:
            raise ValueError(f"the network takes {layers[0][0].shape[1]} inputs but the observation has {self.obs_dim}")
        self.act_dim = int(layers[-1][0].shape[0])
        if self.act_dim != int(model.action_space.shape[0]):
            raise ValueError(f"the network gives {self.act_dim} outputs but the action space has {model.action_space.shape[0]}")
        blocks, table, off = [], [], 0
        for w, b, act in layers:
            dout, din = w.shape
            table.append((din, dout, act, off, off + w.size))
            blocks += [w.T.ravel(), b]  # column-major: see mlp_forward
            off += w.size + b.size
        # float32, as the model holds them (every product is taken in float64: exact conversions), so that
        # half the bytes stream through the cache at every decision; float64 if a weight is not a float32
        w = np.concatenate(blocks)
        w32 = w.astype(np.float32)
        self.weights = np.ascontiguousarray(w32 if np.array_equal(w32, w) else w)
        self.table = np.asarray(table, dtype=np.int64)
        self.width = int(max(max(w.shape) for w, _, _ in layers))
        self.head = head
        self.low = np.asarray(model.action_space.low, dtype=np.float32)
        self.high = np.asarray(model.action_space.high, dtype=np.float32)

    def predict(
        self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> Tuple[np.ndarray, None]:
        if not deterministic:
            raise ValueError("FixedOrderPolicy gives deterministic actions only (deterministic=True)")
        o = np.asarray(observation)
        if o.ndim == 1 and o.shape[0] == self.obs_dim:  # one observation, as a closed loop gives it: one compiled call
            out1 = np.empty(self.act_dim, dtype=np.float32)
            mlp_action(
                o if o.dtype == np.float32 else o.astype(np.float32),
                self.weights,
                self.table,
                self.width,
                self.head,
                self.low,
                self.high,
                out1,
            )
            return out1, None
        single = o.ndim == 1
        o2 = o.reshape(1, -1) if single else o
        if o2.ndim != 2 or o2.shape[1] != self.obs_dim:
            raise ValueError(f"observation must have shape ({self.obs_dim},) or (n, {self.obs_dim}), got {o.shape}")
        # float32 first, as SB3 feeds the network (its tensors are float32), then exactly to float64
        x = (o2 if o2.dtype == np.float32 else o2.astype(np.float32)).astype(np.float64)
        out = np.zeros((len(x), self.act_dim))
        mlp_forward(x, self.weights, self.table, self.width, out)
        a = out.astype(np.float32)
        # elementwise float32 as SB3's (IEEE operations: the same result on any CPU)
        if self.head == HEAD_CLIP:
            a = np.minimum(np.maximum(a, self.low), self.high)  # np.clip's result, without its overhead
        else:
            a = self.low + 0.5 * (a + 1.0) * (self.high - self.low)
        return (a[0] if single else a), None
