#!/usr/bin/python3
"""PyTorch-eager reference of a pmp policy, for `pmp bench policy`.

An independent Python implementation of the architecture in ../shared/design/MODEL.md (image
encoders with FiLM, the fusion variants, the decoder-only X-Block / Transformer score network,
EDM preconditioning and loss, the exponential schedule and DDIM), built from the JSON form of a
pmp policy configuration (`pmp policy config --preset NAME`). It times the same measurements as
the C++ benchmark on random inputs of the same shapes and prints one JSON object on stdout:
the trainable parameter count (which must equal the C++ one) and min/median/p99 timings.

Run with Debian's interpreter (it has torch):
  /usr/bin/python3 benchmarks/train/policy_reference.py --config cfg.json --threads 1
"""
import argparse
import json
import math
import sys
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

IMAGE_NET_MEAN = (0.485, 0.456, 0.406)
IMAGE_NET_STD = (0.229, 0.224, 0.225)


# ------------------------------------------------------------------------------------ encoders


class Film(nn.Module):
    """x <- (1 + gamma(c)) x + beta(c); one zero-initialised Linear(L, 2C)."""

    def __init__(self, cond_dim, channels):
        super().__init__()
        self.proj = nn.Linear(cond_dim, 2 * channels)
        nn.init.zeros_(self.proj.weight)
        nn.init.zeros_(self.proj.bias)

    def forward(self, x, c):
        gamma, beta = self.proj(c)[:, :, None, None].chunk(2, dim=1)
        return x * (1 + gamma) + beta


def norm2d(kind, channels):
    if kind == "group":
        return nn.GroupNorm(max(1, channels // 16), channels)
    return nn.BatchNorm2d(channels)


class Basic(nn.Module):
    expansion = 1

    def __init__(self, cin, planes, stride, norm):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, planes, 3, stride, 1, bias=False)
        self.bn1 = norm2d(norm, planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, 1, 1, bias=False)
        self.bn2 = norm2d(norm, planes)
        self.downsample = None
        if stride != 1 or cin != planes:
            self.downsample = nn.Sequential(nn.Conv2d(cin, planes, 1, stride, bias=False),
                                            norm2d(norm, planes))

    def forward(self, x):
        y = F.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        return F.relu(y + (x if self.downsample is None else self.downsample(x)))


class Bottle(nn.Module):
    expansion = 4

    def __init__(self, cin, planes, stride, norm):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, planes, 1, bias=False)
        self.bn1 = norm2d(norm, planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, stride, 1, bias=False)
        self.bn2 = norm2d(norm, planes)
        self.conv3 = nn.Conv2d(planes, 4 * planes, 1, bias=False)
        self.bn3 = norm2d(norm, 4 * planes)
        self.downsample = None
        if stride != 1 or cin != 4 * planes:
            self.downsample = nn.Sequential(nn.Conv2d(cin, 4 * planes, 1, stride, bias=False),
                                            norm2d(norm, 4 * planes))

    def forward(self, x):
        y = F.relu(self.bn1(self.conv1(x)))
        y = F.relu(self.bn2(self.conv2(y)))
        y = self.bn3(self.conv3(y))
        return F.relu(y + (x if self.downsample is None else self.downsample(x)))


class ResNet(nn.Module):
    def __init__(self, kind, cin, width, cond_dim, norm):
        super().__init__()
        w = width or 64
        block = Bottle if kind == "resnet50" else Basic
        depths = [2, 2, 2, 2] if kind == "resnet18" else [3, 4, 6, 3]
        self.stem = nn.Sequential(nn.Conv2d(cin, w, 7, 2, 3, bias=False), norm2d(norm, w),
                                  nn.ReLU(), nn.MaxPool2d(3, 2, 1))
        self.stages, self.films = nn.ModuleList(), nn.ModuleList()
        c = w
        for s, n in enumerate(depths):
            blocks = []
            for b in range(n):
                blocks.append(block(c, w << s, 2 if (b == 0 and s > 0) else 1, norm))
                c = (w << s) * block.expansion
            self.stages.append(nn.Sequential(*blocks))
            if cond_dim:
                self.films.append(Film(cond_dim, c))
        self.out_dim = c

    def forward(self, x, cond):
        x = self.stem(x)
        for s, stage in enumerate(self.stages):
            x = stage(x)
            if len(self.films) and cond is not None:
                x = self.films[s](x, cond)
        return x.mean((2, 3))


class LayerNormNCHW(nn.Module):
    """LayerNorm over the channel axis of NCHW, written out (ConvNeXt's channels_first LN)."""

    def __init__(self, c):
        super().__init__()
        self.weight = nn.Parameter(torch.ones(c))
        self.bias = nn.Parameter(torch.zeros(c))

    def forward(self, x):
        mu = x.mean(1, keepdim=True)
        var = (x - mu).pow(2).mean(1, keepdim=True)
        x = (x - mu) / torch.sqrt(var + 1e-6)
        return self.weight[:, None, None] * x + self.bias[:, None, None]


class GRN(nn.Module):
    def __init__(self, c):
        super().__init__()
        self.gamma = nn.Parameter(torch.zeros(1, 1, 1, c))
        self.beta = nn.Parameter(torch.zeros(1, 1, 1, c))

    def forward(self, x):  # NHWC
        g = torch.norm(x, p=2, dim=(1, 2), keepdim=True)
        n = g / (g.mean(dim=-1, keepdim=True) + 1e-6)
        return self.gamma * (x * n) + self.beta + x


class NeXtBlock(nn.Module):
    def __init__(self, c):
        super().__init__()
        self.dw = nn.Conv2d(c, c, 7, padding=3, groups=c)
        self.ln = nn.LayerNorm(c, eps=1e-6)
        self.fc1 = nn.Linear(c, 4 * c)
        self.grn = GRN(4 * c)
        self.fc2 = nn.Linear(4 * c, c)

    def forward(self, x):
        y = self.dw(x).permute(0, 2, 3, 1)
        y = self.fc2(self.grn(F.gelu(self.fc1(self.ln(y)))))
        return x + y.permute(0, 3, 1, 2)


CONVNEXT = {"atto": (40, [2, 2, 6, 2]), "femto": (48, [2, 2, 6, 2]), "pico": (64, [2, 2, 6, 2]),
            "nano": (80, [2, 2, 8, 2]), "tiny": (96, [3, 3, 9, 3])}


class ConvNeXt(nn.Module):
    def __init__(self, kind, cin, width, cond_dim):
        super().__init__()
        w, depths = CONVNEXT[kind.split("-")[1]]
        w = width or w
        self.down, self.stages, self.films = nn.ModuleList(), nn.ModuleList(), nn.ModuleList()
        for s, n in enumerate(depths):
            c = w << s
            if s == 0:
                self.down.append(nn.Sequential(nn.Conv2d(cin, c, 4, 4), LayerNormNCHW(c)))
            else:
                self.down.append(nn.Sequential(LayerNormNCHW(c // 2), nn.Conv2d(c // 2, c, 2, 2)))
            self.stages.append(nn.Sequential(*[NeXtBlock(c) for _ in range(n)]))
            if cond_dim:
                self.films.append(Film(cond_dim, c))
        self.out_dim = w << 3
        self.head = nn.LayerNorm(self.out_dim, eps=1e-6)

    def forward(self, x, cond):
        for s in range(4):
            x = self.stages[s](self.down[s](x))
            if len(self.films) and cond is not None:
                x = self.films[s](x, cond)
        return self.head(x.mean((2, 3)))


class View(nn.Module):
    def __init__(self, enc_cfg, cin, cond_dim, d):
        super().__init__()
        kind = enc_cfg["kind"]
        if kind.startswith("resnet"):
            self.net = ResNet(kind, cin, enc_cfg["base_width"], cond_dim, enc_cfg["norm"])
        else:
            self.net = ConvNeXt(kind, cin, enc_cfg["base_width"], cond_dim)
        self.proj = nn.Linear(self.net.out_dim, d)

    def forward(self, x, cond):
        return self.proj(self.net(x, cond))


class PointNet(nn.Module):
    def __init__(self, cin, d):
        super().__init__()
        layers, c = [], cin
        for h in (64, 128, 256):
            layers += [nn.Linear(c, h), nn.LayerNorm(h), nn.ReLU()]
            c = h
        self.mlp = nn.Sequential(*layers)
        self.head = nn.Sequential(nn.Linear(256, d), nn.LayerNorm(d))

    def forward(self, pts):
        return self.head(self.mlp(pts).max(1).values)


class PointPatch(nn.Module):
    def __init__(self, d, layers, heads):
        super().__init__()
        self.point = nn.Sequential(nn.Linear(3, 128), nn.LayerNorm(128), nn.GELU(),
                                   nn.Linear(128, d))
        self.center = nn.Sequential(nn.Linear(3, 128), nn.GELU(), nn.Linear(128, d))
        self.cls = nn.Parameter(torch.randn(1, 1, d) * 0.02)
        self.blocks = nn.ModuleList([Attention(d, heads, False) for _ in range(layers)])
        self.ln = nn.LayerNorm(d)

    def forward(self, patches):
        centers = patches.mean(2)
        tok = self.point(patches - centers[:, :, None]).max(2).values + self.center(centers)
        h = torch.cat([self.cls.expand(patches.shape[0], -1, -1), tok], 1)
        for b in self.blocks:
            h = b(h)
        return self.ln(h[:, 0])


# ------------------------------------------------------------------------------ score network


class RMS(nn.Module):
    def __init__(self, d):
        super().__init__()
        self.weight = nn.Parameter(torch.ones(d))

    def forward(self, x):
        return x * torch.rsqrt(x.pow(2).mean(-1, keepdim=True) + 1e-6) * self.weight


def mlstm_parallel(q, k, v, i, f, eps=1e-6):
    """Stabilised parallel mLSTM (xLSTM's formulation with cumulative log forget gates).
    q, k {B, NH, S, dqk}, v {B, NH, S, dv}, i, f {B, NH, S}."""
    S = q.shape[-2]
    logf = F.logsigmoid(f)
    cum = torch.cat([torch.zeros_like(logf[..., :1]), logf.cumsum(-1)], -1)  # {B, NH, S+1}
    mask = torch.ones(S, S, dtype=torch.bool, device=q.device).tril()
    logd = (cum[..., 1:, None] - cum[..., None, 1:]).masked_fill(~mask, -math.inf) + i[..., None, :]
    m = logd.amax(-1, keepdim=True)
    c = (q @ k.transpose(-2, -1)) / math.sqrt(q.shape[-1]) * torch.exp(logd - m)
    n = torch.maximum(c.sum(-1, keepdim=True).abs(), torch.exp(-m))
    return (c / (n + eps)) @ v


class MLstm(nn.Module):
    def __init__(self, d, heads):
        super().__init__()
        self.h = heads
        self.wq = nn.Linear(d, d // 2, bias=False)
        self.wk = nn.Linear(d, d // 2, bias=False)
        self.wv = nn.Linear(d, d, bias=False)
        self.wo = nn.Linear(d, d, bias=False)
        self.wi = nn.Linear(d, heads)
        self.wf = nn.Linear(d, heads)
        self.proj = nn.Linear(d, d, bias=False)
        self.mh_norm = nn.Parameter(torch.ones(d))

    def forward(self, x):
        B, S, d = x.shape
        split = lambda t: t.view(B, S, self.h, -1).transpose(1, 2)
        cap = lambda g: 15.0 * torch.tanh(g / 15.0)
        h = mlstm_parallel(split(self.wq(x)), split(self.wk(x)), split(self.wv(x)),
                           cap(self.wi(x)).transpose(1, 2), cap(self.wf(x)).transpose(1, 2))
        h = F.layer_norm(h, h.shape[-1:], eps=1e-6).transpose(1, 2).reshape(B, S, d)
        return self.proj(torch.sigmoid(self.wo(x)) * h * self.mh_norm)


class XBlock(nn.Module):
    def __init__(self, d, heads):
        super().__init__()
        hidden = 64 * math.ceil(2.6667 * d / 64)
        self.n1, self.n2 = RMS(d), RMS(d)
        self.cell = MLstm(d, heads)
        self.w_gate = nn.Linear(d, hidden, bias=False)
        self.w_up = nn.Linear(d, hidden, bias=False)
        self.w_down = nn.Linear(hidden, d, bias=False)

    def forward(self, x):
        x = x + self.cell(self.n1(x))
        z = self.n2(x)
        return x + self.w_down(F.silu(self.w_gate(z)) * self.w_up(z))


class Attention(nn.Module):
    """Pre-norm transformer block (LN, MHA, LN, GELU MLP 4d)."""

    def __init__(self, d, heads, causal):
        super().__init__()
        self.h, self.causal = heads, causal
        self.ln1, self.ln2 = nn.LayerNorm(d), nn.LayerNorm(d)
        self.qkv = nn.Linear(d, 3 * d)
        self.o = nn.Linear(d, d)
        self.mlp = nn.Sequential(nn.Linear(d, 4 * d), nn.GELU(), nn.Linear(4 * d, d))

    def forward(self, x):
        B, S, d = x.shape
        q, k, v = self.qkv(self.ln1(x)).view(B, S, 3, self.h, d // self.h).permute(2, 0, 3, 1, 4)
        a = F.scaled_dot_product_attention(q, k, v, is_causal=self.causal) if hasattr(
            F, "scaled_dot_product_attention") else self._attend(q, k, v)
        x = x + self.o(a.transpose(1, 2).reshape(B, S, d))
        return x + self.mlp(self.ln2(x))

    def _attend(self, q, k, v):
        s = q @ k.transpose(-2, -1) / math.sqrt(q.shape[-1])
        if self.causal:
            S = s.shape[-1]
            s = s.masked_fill(torch.ones(S, S, dtype=torch.bool).triu(1), -math.inf)
        return s.softmax(-1) @ v


class Score(nn.Module):
    def __init__(self, bb, action_dim, horizon, cond_tokens):
        super().__init__()
        d = bb["width"]
        self.d, self.horizon = d, horizon
        self.sigma_mlp = nn.Sequential(nn.Linear(d, 2 * d), nn.Mish(), nn.Linear(2 * d, d))
        self.act_in = nn.Linear(action_dim, d)
        self.act_out = nn.Linear(d, action_dim)
        self.pos = nn.Parameter(torch.randn(1, cond_tokens + horizon, d) * 0.02)
        if bb["kind"] == "xblock":
            self.blocks = nn.ModuleList([XBlock(d, bb["heads"]) for _ in range(bb["blocks"])])
            self.final = RMS(d)
        else:
            self.blocks = nn.ModuleList(
                [Attention(d, bb["heads"], True) for _ in range(bb["blocks"])])
            self.final = nn.LayerNorm(d)

    def forward(self, x_in, c_noise, cond):
        half = self.d // 2
        freq = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=x_in.dtype) / half)
        arg = c_noise[:, None] * freq[None]
        s_tok = self.sigma_mlp(torch.cat([arg.sin(), arg.cos()], -1))[:, None]
        h = torch.cat([s_tok, torch.cat([cond, self.act_in(x_in)], 1) + self.pos], 1)
        for b in self.blocks:
            h = b(h)
        return self.act_out(self.final(h)[:, -self.horizon:])


# ------------------------------------------------------------------------------------- policy

POINT_VARIANTS = ("pointnet-xyz", "pointnet-color", "pointpatch")


class Policy(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        self.cfg = cfg
        d = cfg["backbone"]["width"]
        lang = cfg["language"]
        has_lang = lang["source"] != "none"
        film = lang["dim"] if has_lang and cfg["encoder"]["film"] else 0
        v = cfg["variant"]
        tokens = 0
        self.lang_proj = nn.Linear(lang["dim"], d) if has_lang else None
        tokens += int(has_lang)
        self.vocab = (nn.Embedding(len(lang["vocabulary"]), lang["dim"])
                      if lang["source"] == "vocabulary" else None)
        self.views = nn.ModuleList()
        if v not in POINT_VARIANTS:
            mods = {"rgb": [("rgb", 3)], "depth": [("depth", 1)], "pmp-xyz": [("xyz", 3)],
                    "pmp-6ch": [("rgbxyz", 6)]}.get(v, [("rgb", 3), ("xyz", 3)])
            for _ in cfg["cameras"]:
                self.views.append(nn.ModuleDict(
                    {m: View(cfg["encoder"], c, film, d) for m, c in mods}))
                tokens += 2 if v == "pmp" else 1
        if v == "pmp-attn":
            self.fusion = nn.ModuleList(
                [Attention(d, cfg["backbone"]["heads"], False) for _ in range(cfg["fusion_layers"])])
            self.fusion_cls = nn.Parameter(torch.randn(1, 1, d) * 0.02)
            self.fusion_mod = nn.Parameter(torch.randn(1, 2, d) * 0.02)
        self.points = None
        if v in ("pointnet-xyz", "pointnet-color"):
            self.points = PointNet(3 if v == "pointnet-xyz" else 6, d)
        elif v == "pointpatch":
            self.points = PointPatch(d, cfg["points"]["patch_layers"], cfg["points"]["patch_heads"])
        tokens += int(self.points is not None)
        self.state = nn.Linear(cfg["state_dim"], d) if cfg["state_dim"] > 0 else None
        tokens += int(self.state is not None)
        self.score = Score(cfg["backbone"], cfg["action_dim"], cfg["horizon"], tokens)
        self.register_buffer("mean", torch.tensor(IMAGE_NET_MEAN).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(IMAGE_NET_STD).view(1, 3, 1, 1))

    def encode(self, obs):
        out = []
        lang = None
        if self.vocab is not None:
            lang = self.vocab(obs["lang_id"])
        elif self.lang_proj is not None:
            lang = obs["lang_emb"]
        if lang is not None:
            out.append(self.lang_proj(lang))
        film = lang if self.cfg["encoder"]["film"] else None
        v = self.cfg["variant"]
        for c, view in enumerate(self.views):
            name = self.cfg["cameras"][c]["name"]
            ins = {}
            if name in obs["rgb"]:
                ins["rgb"] = ((obs["rgb"][name].permute(0, 3, 1, 2).float() / 255.0) - self.mean) / self.std
            if name in obs["pointmap"]:
                ins["xyz"] = obs["pointmap"][name].permute(0, 3, 1, 2)
            if name in obs["depth"]:
                ins["depth"] = obs["depth"][name][:, None]
            if v == "pmp-6ch":
                out.append(view["rgbxyz"](torch.cat([ins["xyz"], ins["rgb"]], 1), film))
                continue
            toks = [view[m](ins[m], film) for m in view.keys()]
            if v == "pmp-add":
                out.append(toks[0] + toks[1])
            elif v == "pmp-attn":
                h = torch.cat([self.fusion_cls.expand(toks[0].shape[0], -1, -1),
                               torch.stack(toks, 1) + self.fusion_mod], 1)
                for b in self.fusion:
                    h = b(h)
                out.append(h[:, 0])
            else:
                out += toks
        if isinstance(self.points, PointNet):
            out.append(self.points(obs["cloud"]))
        elif self.points is not None:
            out.append(self.points(obs["patches"]))
        if self.state is not None:
            out.append(self.state(obs["state"]))
        return torch.stack(out, 1)

    def precondition(self, sigma):
        sd = self.cfg["edm"]["sigma_data"]
        s = sigma.view(-1, 1, 1)
        return (sd ** 2 / (s ** 2 + sd ** 2), s * sd / (s ** 2 + sd ** 2).sqrt(),
                1 / (s ** 2 + sd ** 2).sqrt(), sigma.log() / 4)

    def denoise(self, x, sigma, cond):
        c_skip, c_out, c_in, c_noise = self.precondition(sigma)
        return c_skip * x + c_out * self.score(c_in * x, c_noise, cond)

    def train_sigma(self, n):
        e = self.cfg["edm"]
        cdf = lambda s: 1 / (1 + math.exp(-(math.log(s) - e["sigma_loc"]) / e["sigma_scale"]))
        lo, hi = cdf(e["sigma_min"]), cdf(e["sigma_max"])
        u = torch.rand(n, dtype=torch.float64) * (hi - lo) + lo
        return torch.exp(e["sigma_loc"] + e["sigma_scale"] * torch.logit(u)).float()

    def loss(self, obs, actions):
        cond = self.encode(obs)
        sigma = self.train_sigma(actions.shape[0])
        c_skip, c_out, c_in, c_noise = self.precondition(sigma)
        x = actions + sigma.view(-1, 1, 1) * torch.randn_like(actions)
        return (self.score(c_in * x, c_noise, cond) - (actions - c_skip * x) / c_out).pow(2).mean()

    def schedule(self, steps):
        e = self.cfg["edm"]
        s = torch.linspace(math.log(e["sigma_max"]), math.log(e["sigma_min"]), steps,
                           dtype=torch.float64).exp()
        return torch.cat([s, s.new_zeros(1)]).tolist()


def example(cfg, batch):
    obs = {"rgb": {}, "pointmap": {}, "depth": {}}
    v = cfg["variant"]
    for cam in cfg["cameras"]:
        if v in POINT_VARIANTS:
            break
        h, w = cam["height"], cam["width"]
        if v not in ("pmp-xyz", "depth"):
            obs["rgb"][cam["name"]] = torch.randint(0, 256, (batch, h, w, 3), dtype=torch.uint8)
        if v not in ("rgb", "depth"):
            obs["pointmap"][cam["name"]] = torch.randn(batch, h, w, 3)
        if v == "depth":
            obs["depth"][cam["name"]] = torch.rand(batch, h, w) * 2
    obs["cloud"] = torch.cat([torch.randn(batch, 1024, 3), torch.rand(batch, 1024, 3)], -1)
    if v == "pointnet-xyz":
        obs["cloud"] = obs["cloud"][..., :3]
    obs["patches"] = torch.randn(batch, 256, 32, 3)
    obs["state"] = torch.randn(batch, max(1, cfg["state_dim"]))
    lang = cfg["language"]
    if lang["source"] == "vocabulary":
        obs["lang_id"] = torch.randint(0, len(lang["vocabulary"]), (batch,))
    else:
        obs["lang_emb"] = torch.randn(batch, lang["dim"])
    return obs


def median(v):
    v, n = sorted(v), len(v)
    return v[n // 2] if n % 2 else 0.5 * (v[n // 2 - 1] + v[n // 2])


class Runs:
    """Wall-clock and process CPU times (ms) of repeated runs."""

    def __init__(self):
        self.wall, self.cpu = [], []

    def add(self, start, end):
        self.wall.append(end[0] - start[0])
        self.cpu.append(end[1] - start[1])

    def stats(self):
        w, n = sorted(self.wall), len(self.wall)
        return {"min_ms": w[0], "median_ms": median(w), "p99_ms": w[min(n - 1, math.ceil(0.99 * n) - 1)],
                "cpu_min_ms": min(self.cpu), "cpu_median_ms": median(self.cpu), "runs": n}


def clock():
    return time.perf_counter() * 1000.0, time.process_time() * 1000.0


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--config", required=True, nargs="+",
                    help="policy configuration JSON file (several with --count-only)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--batch", type=int, default=1)
    ap.add_argument("--steps", type=int, default=0, help="DDIM steps (0 = the config's)")
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--train-batches", default="32", help="comma-separated; empty skips")
    ap.add_argument("--train-runs", type=int, default=3)
    ap.add_argument("--count-only", action="store_true",
                    help='print {"parameters": [count per config]} only')
    a = ap.parse_args()
    if a.count_only:
        counts = []
        for path in a.config:
            with open(path) as f:
                model = Policy(json.load(f))
            counts.append(sum(p.numel() for p in model.parameters() if p.requires_grad))
        print(json.dumps({"parameters": counts}))
        return
    if len(a.config) != 1:
        ap.error("--config: one file unless --count-only")
    with open(a.config[0]) as f:
        cfg = json.load(f)
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    model = Policy(cfg)
    n_params = sum(p.numel() for p in model.parameters() if p.requires_grad)
    result = {"implementation": "pytorch-eager", "torch": torch.__version__,
              "threads": torch.get_num_threads(), "parameters": n_params}
    steps = a.steps or cfg["edm"]["sampling_steps"]
    H, A = cfg["horizon"], cfg["action_dim"]

    model.eval()
    obs = example(cfg, a.batch)
    sigmas = model.schedule(steps)
    per_step = [Runs() for _ in range(steps)]

    def predict(record):
        cond = model.encode(obs)
        x = torch.randn(a.batch, H, A) * sigmas[0]
        for i in range(steps):
            t0 = clock()
            d = model.denoise(x, torch.full((a.batch,), sigmas[i]), cond)
            if record:
                per_step[i].add(t0, clock())
            r = sigmas[i + 1] / sigmas[i]
            x = r * x + (1 - r) * d
        return x

    with torch.inference_mode():
        for _ in range(2):
            predict(False)
        pred, enc, bb = Runs(), Runs(), Runs()
        for _ in range(a.runs):
            t0 = clock()
            predict(False)
            pred.add(t0, clock())
        for _ in range(a.runs):
            t0 = clock()
            cond = model.encode(obs)
            enc.add(t0, clock())
        for _ in range(a.runs):
            predict(True)
        x = torch.randn(a.batch, H, A)
        one = torch.ones(a.batch)
        for _ in range(a.runs):
            t0 = clock()
            model.denoise(x, one, cond)
            bb.add(t0, clock())
    result.update({"batch": a.batch, "ddim_steps": steps, "predict": pred.stats(),
                   "encode": enc.stats(), "backbone_pass": bb.stats(),
                   "denoise_steps": [s.stats() for s in per_step]})

    model.train()
    result["train"] = []
    for tb in [int(b) for b in a.train_batches.split(",") if b.strip()]:
        tobs = example(cfg, tb)
        acts = torch.rand(tb, H, A) * 2 - 1
        fwd, bwd, step, bbfb = Runs(), Runs(), Runs(), Runs()
        for r in range(a.train_runs + 1):
            model.zero_grad(set_to_none=True)
            t0 = clock()
            loss = model.loss(tobs, acts)
            t1 = clock()
            loss.backward()
            t2 = clock()
            # The backbone alone: forward + backward with the observation tokens fixed.
            with torch.no_grad():
                cond = model.encode(tobs)
            t3 = clock()
            sigma = model.train_sigma(tb)
            c_skip, c_out, c_in, c_noise = model.precondition(sigma)
            xn = acts + sigma.view(-1, 1, 1) * torch.randn_like(acts)
            (model.score(c_in * xn, c_noise, cond) - (acts - c_skip * xn) / c_out).pow(2).mean().backward()
            t4 = clock()
            if r > 0:  # the first is warm-up
                fwd.add(t0, t1)
                bwd.add(t1, t2)
                step.add(t0, t2)
                bbfb.add(t3, t4)
        result["train"].append({"batch": tb, "step": step.stats(), "forward": fwd.stats(),
                                "backward": bwd.stats(), "backbone_forward_backward": bbfb.stats()})
    print(json.dumps(result))


if __name__ == "__main__":
    sys.exit(main())
