"""The reference computation in plain PyTorch, as spec/REFERENCE.md describes it, written
for this project to time the reference side by side with the Rust implementation.

It is checked against the golden tensors first (when ../shared/golden is present), so the
timings are of the function the reference computes. Each measurement runs in a fresh
process so that its peak resident memory is its own.

    python scripts/reference_bench.py [--json] [--runs 3]
"""
import argparse, json, os, resource, subprocess, sys, time
import torch
import torch.nn as nn
import torch.nn.functional as F


def square_distance(a, b):
    return torch.sum((a[:, :, None] - b[:, None]) ** 2, dim=-1)


def index_points(points, idx):
    b = points.shape[0]
    batch = torch.arange(b).view([b] + [1] * (idx.dim() - 1)).expand_as(idx)
    return points[batch, idx]


def knn(q, p, k):
    return square_distance(q, p).argsort()[:, :, :k]


def dilated_knn(q, p, k):
    return square_distance(q, p).argsort()[:, :, 0 : 2 * k : 2]


def ball_query(q, p, radius, k):
    b, s, _ = q.shape
    n = p.shape[1]
    idx = torch.arange(n).view(1, 1, n).repeat(b, s, 1)
    idx[square_distance(q, p) > radius**2] = n
    idx = idx.sort(dim=-1)[0][:, :, :k]
    first = idx[:, :, 0:1].expand_as(idx)
    mask = idx == n
    idx[mask] = first[mask]
    return idx


def fps(xyz, s):
    b, n, _ = xyz.shape
    centroids = torch.zeros(b, s, dtype=torch.long)
    distance = torch.ones(b, n) * 1e10
    farthest = torch.zeros(b, dtype=torch.long)
    batch = torch.arange(b)
    for i in range(s):
        centroids[:, i] = farthest
        centroid = xyz[batch, farthest, :].view(b, 1, 3)
        distance = torch.min(distance, torch.sum((xyz - centroid) ** 2, -1))
        farthest = torch.max(distance, -1)[1]
    return centroids


class Attention(nn.Module):
    def __init__(self, d_points, d, k, mode, deep=False):
        super().__init__()
        self.fc1 = nn.Sequential(nn.Linear(d_points, d), nn.Dropout(0.2))
        self.fc2 = nn.Sequential(nn.Linear(d, d_points), nn.Dropout(0.2))
        if deep:
            self.fc_delta = nn.Sequential(nn.Linear(3, d), nn.ReLU(), nn.Linear(d, d), nn.ReLU(), nn.Linear(d, d), nn.ReLU())
        else:
            self.fc_delta = nn.Sequential(nn.Linear(3, d), nn.ReLU(), nn.Linear(d, d))
        self.fc_gamma = nn.Sequential(nn.Linear(d, d), nn.Dropout(0.2), nn.ReLU(), nn.Linear(d, d), nn.Dropout(0.2))
        self.w_qs = nn.Sequential(nn.Linear(d, d, bias=False), nn.Dropout(0.2))
        self.w_ks = nn.Sequential(nn.Linear(d, d, bias=False), nn.Dropout(0.2))
        self.w_vs = nn.Sequential(nn.Linear(d, d, bias=False), nn.Dropout(0.2))
        self.k, self.mode = k, mode

    def forward(self, xyz1, f1, xyz2=None, f2=None):
        cross = xyz2 is not None
        if not cross:
            xyz2, f2 = xyz1, f1
        if self.mode == "ball":
            idx = ball_query(xyz1, xyz2, 2.0, self.k)
        else:
            idx = dilated_knn(xyz1, xyz2, self.k)
        x1 = self.fc1(f1)
        x2 = self.fc1(f2) if cross else x1
        q, k, v = self.w_qs(x1), index_points(self.w_ks(x2), idx), index_points(self.w_vs(x2), idx)
        pos = self.fc_delta(xyz1[:, :, None] - index_points(xyz2, idx))
        attn = self.fc_gamma(q[:, :, None] - k + pos)
        attn = F.softmax(attn / (k.size(-1) ** 0.5), dim=-2)
        res = torch.einsum("bmnf,bmnf->bmf", attn, v + pos)
        return self.fc2(res) + f1, attn


class SetAbstraction(nn.Module):
    def __init__(self, npoint, k, channels):
        super().__init__()
        self.npoint, self.k = npoint, k
        self.mlp_convs = nn.ModuleList(nn.Conv2d(a, b, 1) for a, b in zip(channels[:-1], channels[1:]))
        self.mlp_bns = nn.ModuleList(nn.BatchNorm2d(c) for c in channels[1:])

    def forward(self, xyz, points):
        new_xyz = index_points(xyz, fps(xyz, self.npoint))
        idx = knn(new_xyz, xyz, self.k)
        g = torch.cat([index_points(xyz, idx) - new_xyz[:, :, None], index_points(points, idx)], -1)
        g = g.permute(0, 3, 2, 1)
        for conv, bn in zip(self.mlp_convs, self.mlp_bns):
            g = F.relu(bn(conv(g)))
        return new_xyz, torch.max(g, 2)[0].transpose(1, 2)


class TransitionDown(nn.Module):
    def __init__(self, npoint, k, channels):
        super().__init__()
        self.sa = SetAbstraction(npoint, k, channels)

    def forward(self, xyz, points):
        return self.sa(xyz, points)


class SwapAxes(nn.Module):
    def forward(self, x):
        return x.transpose(1, 2)


class TransitionUp(nn.Module):
    def __init__(self, dim1, dim2, dim_out):
        super().__init__()
        self.fc1 = nn.Sequential(nn.Linear(dim1, dim_out), SwapAxes(), nn.BatchNorm1d(dim_out), SwapAxes(), nn.ReLU())
        self.fc2 = nn.Sequential(nn.Linear(dim2, dim_out), SwapAxes(), nn.BatchNorm1d(dim_out), SwapAxes(), nn.ReLU())

    def forward(self, xyz1, points1, xyz2, points2):
        a, b = self.fc1(points1), self.fc2(points2)
        d, idx = square_distance(xyz2, xyz1).sort(dim=-1)
        d, idx = d[:, :, :3], idx[:, :, :3]
        recip = 1.0 / (d + 1e-8)
        w = recip / recip.sum(dim=2, keepdim=True)
        return torch.sum(index_points(a, idx) * w[..., None], dim=2) + b


class Encoder(nn.Module):
    def __init__(self, n, d, k, nblocks, deep):
        super().__init__()
        self.fc1 = nn.Sequential(nn.Linear(4, 32), nn.ReLU(), nn.Linear(32, 32))
        self.transformer1 = Attention(32, d, k, "ball")
        self.transition_downs = nn.ModuleList()
        self.transformers = nn.ModuleList()
        for i in range(nblocks):
            c = 32 * 2 ** (i + 1)
            self.transition_downs.append(TransitionDown(n // 4 ** (i + 1), k, [c // 2 + 3, c, c]))
            self.transformers.append(Attention(c, d, k, "ball" if i == 0 else "dilated"))
        self.cross_attention = Attention(32 * 2**nblocks, d, k, "dilated", deep)

    def frame(self, x):
        xyz = x[..., :3]
        f = self.transformer1(xyz, self.fc1(x))[0]
        levels = [(xyz, f)]
        for td, tf in zip(self.transition_downs, self.transformers):
            xyz, f = td(xyz, f)
            f = tf(xyz, f)[0]
            levels.append((xyz, f))
        return levels

    def forward(self, x1, x2):
        a, b = self.frame(x1), self.frame(x2)
        return self.cross_attention(a[-1][0], a[-1][1], b[-1][0], b[-1][1])[0], a


class Eve(nn.Module):
    def __init__(self, n=512, d=512, k=16, nblocks=2):
        super().__init__()
        self.backbone = Encoder(n, d, k, nblocks, False)
        self.fc_speed2 = nn.Sequential(nn.Linear(32 * 2**nblocks, 256), nn.ReLU())
        self.fc_speed3 = nn.Sequential(nn.Linear(256, 64), nn.ReLU(), nn.Linear(64, 1))

    def forward(self, x1, x2):
        return self.fc_speed3(self.fc_speed2(self.backbone(x1, x2)[0].mean(1)))


class Mos(nn.Module):
    def __init__(self, n=512, d=512, k=16, nblocks=2):
        super().__init__()
        top = 32 * 2**nblocks
        self.encoder = Encoder(n, d, k, nblocks, True)
        self.fc2 = nn.Sequential(nn.Linear(top, 512), nn.ReLU(), nn.Linear(512, 512), nn.ReLU(), nn.Linear(512, top))
        self.transformer2 = Attention(top, d, k, "dilated")
        self.transition_ups = nn.ModuleList()
        self.transformers = nn.ModuleList()
        for i in range(nblocks):
            c = 32 * 2 ** (nblocks - i)
            self.transition_ups.append(TransitionUp(c, c // 2, c // 2))
            self.transformers.append(Attention(c // 2, d, k, "ball" if i + 1 == nblocks else "dilated"))
        self.mlp = nn.Sequential(nn.Linear(32, 64), nn.ReLU(), nn.Linear(64, 64), nn.ReLU(), nn.Linear(64, 2))

    def forward(self, x1, x2):
        f, levels = self.encoder(x1, x2)
        xyz = levels[-1][0]
        f = self.transformer2(xyz, self.fc2(f))[0]
        for i, (tu, tf) in enumerate(zip(self.transition_ups, self.transformers)):
            fine_xyz, fine_f = levels[-i - 2]
            f = tf(fine_xyz, tu(xyz, f, fine_xyz, fine_f))[0]
            xyz = fine_xyz
        return self.mlp(f)


def check_golden(golden):
    from safetensors.torch import load_file

    worst = 0.0
    for task, cls in [("eve", Eve), ("mos", Mos)]:
        m = cls(n=128, d=64).eval()
        m.load_state_dict(load_file(os.path.join(golden, f"small.{task}.weights.safetensors")))
        g = load_file(os.path.join(golden, f"small.{task}.eval.safetensors"))
        with torch.no_grad():
            out = m(g["x1"], g["x2"])
        err = ((out - g["output"]).norm() / g["output"].norm()).item()
        if err > 1e-4:
            sys.exit(f"the Python reference does not reproduce golden {task}: rel err {err}")
        worst = max(worst, err)
    return worst


def radar(b, n):
    return torch.rand(b, n, 4) * torch.tensor([40.0, 49.0, 4.0, 14.0]) + torch.tensor([-20.0, 1.0, -2.0, -10.0])


def measure(what, runs):
    torch.manual_seed(3108)
    if what == "inference":
        eve, mos = Eve().eval(), Mos().eval()
        x1, x2 = radar(1, 512), radar(1, 512)

        def step():
            with torch.no_grad():
                s = eve(x1, x2)
                mos(x1, x2)
    else:
        model = Eve() if what == "eve" else Mos()
        opt = torch.optim.Adam(model.parameters(), lr=1e-3, weight_decay=1e-3)
        x1, x2 = radar(4, 512), radar(4, 512)
        seg = torch.randint(0, 2, (4, 512))
        speed = torch.rand(4, 1) * 15

        def step():
            out = model(x1, x2)
            if what == "eve":
                proj = x1[..., 1] / x1[..., :2].norm(dim=-1)
                loss = F.mse_loss(out, speed) + (x1[..., 3] + out * proj).abs()[seg == 0].mean()
            else:
                loss = F.cross_entropy(out.reshape(-1, 2), seg.reshape(-1))
            opt.zero_grad()
            loss.backward()
            opt.step()

    step()
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        step()
        times.append(time.perf_counter() - t)
    times.sort()
    peak_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 / 1024
    return {"median_s": times[len(times) // 2], "peak_rss_gb": peak_gb}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--one", choices=["eve", "mos", "inference"], help="time one row in this process")
    ap.add_argument("--check", action="store_true", help="only the golden check, as JSON")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    if a.one:
        print(json.dumps(measure(a.one, a.runs)))
        return
    golden = os.path.join(os.path.dirname(__file__), "../../shared/golden")
    if a.check:
        print(json.dumps({"golden_check": check_golden(golden) if os.path.isdir(golden) else None}))
        return
    rows = {"golden_check": check_golden(golden) if os.path.isdir(golden) else None}
    for what in ["eve", "mos", "inference"]:
        out = subprocess.run([sys.executable, __file__, "--one", what, "--runs", str(a.runs), "--threads", str(a.threads)],
                             capture_output=True, text=True, check=True)
        rows[what] = json.loads(out.stdout)
    if a.json:
        print(json.dumps(rows, indent=2))
    else:
        print(f"reference (PyTorch, {a.threads} threads), golden check rel err {rows['golden_check']}")
        for what in ["eve", "mos", "inference"]:
            r = rows[what]
            print(f"  {what:10s} median {r['median_s']:.3f} s, peak RSS {r['peak_rss_gb']:.2f} GB")


if __name__ == "__main__":
    main()
