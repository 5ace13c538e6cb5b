#!/usr/bin/python3
"""Golden values for tests/train/test_diffusion.cpp: an mLSTM layer, an X-Block and one EDM
denoising step (score network + DDIM update), computed by an independent float64 PyTorch
reference with weights from a seeded numpy RNG.

The reference runs the mLSTM cell in its recurrent (step-by-step) form, so the C++ parallel
form is checked against a different computation of the same equations (MODEL.md §3, §4).

Output: golden.json (name -> offset/shape) and golden.bin (little-endian float32), both in the
directory of this script. Names match the C++ modules' named_parameters().

Run with Debian's interpreter: /usr/bin/python3 tests/train/golden/make_golden.py
"""
import json
import math
import os

import numpy as np
import torch

torch.set_default_dtype(torch.float64)
rng = np.random.default_rng(20250611)
D, NH, S, B = 16, 2, 8, 2
A, H, T = 3, 4, 2
SIGMA_DATA = 0.5
out = {}


def rand(shape, scale=1.0):
    return torch.tensor(rng.standard_normal(shape) * scale)


def put(name, t):
    out[name] = t.detach().to(torch.float64).numpy().astype(np.float32)


def ffn_size(d):
    return 64 * math.ceil(2.6667 * d / 64)


def mlstm_weights(prefix):
    w = {
        "q.weight": rand((D // 2, D), 0.3),
        "k.weight": rand((D // 2, D), 0.3),
        "v.weight": rand((D, D), 0.3),
        "ogate.weight": rand((D, D), 0.3),
        # Large gate weights so that some pre-activations pass the soft cap of 15.
        "igate.weight": rand((NH, D), 4.0),
        "igate.bias": rand((NH,), 1.0),
        "fgate.weight": rand((NH, D), 4.0),
        "fgate.bias": torch.tensor(np.linspace(3.0, 6.0, NH)),
        "out.weight": rand((D, D), 0.3),
        "norm_weight": 1.0 + rand((D,), 0.1),
    }
    for k, v in w.items():
        put(prefix + k, v)
    return w


def mlstm_cell_recurrent(q, k, v, ig, fg, eps=1e-6):
    # q, k {dqk}, v {dv} per step; gates scalars. State starts at C = 0, n = 0, m = -inf.
    dqk, dv = q.shape[-1], v.shape[-1]
    C = torch.zeros(dqk, dv)
    n = torch.zeros(dqk)
    m = torch.tensor(-math.inf)
    hs = []
    for t in range(q.shape[0]):
        logf = torch.nn.functional.logsigmoid(fg[t])
        m_new = torch.maximum(logf + m, ig[t])
        i_p = torch.exp(ig[t] - m_new)
        f_p = torch.exp(logf + m - m_new)
        C = f_p * C + i_p * torch.outer(k[t], v[t])
        n = f_p * n + i_p * k[t]
        qs = q[t] / math.sqrt(dqk)
        h = (C.T @ qs) / (torch.maximum((n @ qs).abs(), torch.exp(-m_new)) + eps)
        hs.append(h)
        m = m_new
    return torch.stack(hs)


def mlstm_layer(w, x):
    cap = lambda g: 15.0 * torch.tanh(g / 15.0)
    q = x @ w["q.weight"].T
    k = x @ w["k.weight"].T
    v = x @ w["v.weight"].T
    ig = cap(x @ w["igate.weight"].T + w["igate.bias"])
    fg = cap(x @ w["fgate.weight"].T + w["fgate.bias"])
    o = torch.sigmoid(x @ w["ogate.weight"].T)
    dqk, dv = D // 2 // NH, D // NH
    y = torch.zeros(x.shape[0], x.shape[1], D)
    for b in range(x.shape[0]):
        heads = []
        for h in range(NH):
            hh = mlstm_cell_recurrent(q[b, :, h * dqk:(h + 1) * dqk], k[b, :, h * dqk:(h + 1) * dqk],
                                      v[b, :, h * dv:(h + 1) * dv], ig[b, :, h], fg[b, :, h])
            mu = hh.mean(-1, keepdim=True)
            var = ((hh - mu) ** 2).mean(-1, keepdim=True)
            heads.append((hh - mu) / torch.sqrt(var + 1e-6))
        y[b] = torch.cat(heads, -1)
    y = y * w["norm_weight"]
    return (o * y) @ w["out.weight"].T


def rms(x, w):
    return x / torch.sqrt((x * x).mean(-1, keepdim=True) + 1e-6) * w


def xblock_weights(prefix):
    w = {"norm_mlstm.weight": 1.0 + rand((D,), 0.1)}
    put(prefix + "norm_mlstm.weight", w["norm_mlstm.weight"])
    w["mlstm"] = mlstm_weights(prefix + "mlstm.")
    F = ffn_size(D)
    for k, shape in [("norm_ffn.weight", (D,)), ("ffn.gate.weight", (F, D)),
                     ("ffn.up.weight", (F, D)), ("ffn.down.weight", (D, F))]:
        w[k] = 1.0 + rand(shape, 0.1) if k.startswith("norm") else rand(shape, 0.2)
        put(prefix + k, w[k])
    return w


def xblock(w, x):
    h = x + mlstm_layer(w["mlstm"], rms(x, w["norm_mlstm.weight"]))
    z = rms(h, w["norm_ffn.weight"])
    f = (torch.nn.functional.silu(z @ w["ffn.gate.weight"].T) * (z @ w["ffn.up.weight"].T))
    return h + f @ w["ffn.down.weight"].T


# 1. mLSTM layer.
w = mlstm_weights("mlstm/")
x = rand((B, S, D))
put("mlstm/input", x)
put("mlstm/output", mlstm_layer(w, x))

# 2. X-Block.
w = xblock_weights("xblock/")
x = rand((B, S, D))
put("xblock/input", x)
put("xblock/output", xblock(w, x))

# 3. One denoising step of the score network (1 X-Block) and the DDIM update.
p = "step/"
sw = {}
for k, shape, scale in [("sigma_fc1.weight", (2 * D, D), 0.2), ("sigma_fc1.bias", (2 * D,), 0.1),
                        ("sigma_fc2.weight", (D, 2 * D), 0.2), ("sigma_fc2.bias", (D,), 0.1),
                        ("action_in.weight", (D, A), 0.3), ("action_in.bias", (D,), 0.1),
                        ("action_out.weight", (A, D), 0.3), ("action_out.bias", (A,), 0.1),
                        ("positions", (1, T + H, D), 0.1), ("final_norm.weight", (D,), 0.1)]:
    sw[k] = (1.0 + rand(shape, scale)) if k == "final_norm.weight" else rand(shape, scale)
    put(p + k, sw[k])
blk = xblock_weights(p + "blocks.0.")
sigma = torch.tensor([1.857, 0.0431])
sigma_next = torch.tensor([0.0431, 0.001])
x = rand((B, H, A)) * sigma.view(-1, 1, 1)
cond = rand((B, T, D))
put(p + "x", x)
put(p + "sigma", sigma)
put(p + "sigma_next", sigma_next)
put(p + "cond", cond)

sd2 = SIGMA_DATA ** 2
s = sigma.view(-1, 1, 1)
c_skip = sd2 / (s ** 2 + sd2)
c_out = s * SIGMA_DATA / torch.sqrt(s ** 2 + sd2)
c_in = 1.0 / torch.sqrt(s ** 2 + sd2)
c_noise = torch.log(sigma) / 4.0
half = D // 2
freqs = torch.exp(-math.log(10000.0) * torch.arange(half) / half)
args = c_noise[:, None] * freqs[None]
emb = torch.cat([torch.sin(args), torch.cos(args)], -1)
hid = emb @ sw["sigma_fc1.weight"].T + sw["sigma_fc1.bias"]
hid = hid * torch.tanh(torch.nn.functional.softplus(hid))  # Mish
sig_tok = (hid @ sw["sigma_fc2.weight"].T + sw["sigma_fc2.bias"])[:, None]
act_tok = (c_in * x) @ sw["action_in.weight"].T + sw["action_in.bias"]
seq = torch.cat([sig_tok, torch.cat([cond, act_tok], 1) + sw["positions"]], 1)
seq = rms(xblock(blk, seq), sw["final_norm.weight"])
F = seq[:, -H:] @ sw["action_out.weight"].T + sw["action_out.bias"]
denoised = c_skip * x + c_out * F
ratio = (sigma_next / sigma).view(-1, 1, 1)
put(p + "denoised", denoised)
put(p + "x_next", ratio * x + (1 - ratio) * denoised)

here = os.path.dirname(os.path.abspath(__file__))
index, blob, offset = {}, [], 0
for name in sorted(out):
    a = np.ascontiguousarray(out[name], dtype="<f4")
    index[name] = {"offset": offset, "shape": list(a.shape)}
    blob.append(a.tobytes())
    offset += a.size
with open(os.path.join(here, "golden.bin"), "wb") as f:
    f.write(b"".join(blob))
with open(os.path.join(here, "golden.json"), "w") as f:
    json.dump({"generator": "make_golden.py", "dtype": "float32", "tensors": index}, f, indent=1)
print(f"{len(index)} tensors, {offset * 4} bytes")
