# Builds moseve.pt and stream.pt from the traced pieces in a stage folder (argv 1) and
# stamps every file with the metadata (argv 2). Run by `radarmoseve export`
# (src/commands/export.rs embeds this file); the Rust stream (src/predict/stream.rs) is
# the same computation, and tests/export.rs checks the two agree frame by frame.
import io, json, os, sys, torch
from typing import List, Tuple

stage, meta = sys.argv[1], sys.argv[2]
cfg = json.loads(meta)

class MosEve(torch.nn.Module):
    """(P_t, P_t-a, P_t-2a) raw frames 1xNx4 -> (ego speed of t 1x1, logits of t 1xNx2)."""
    def __init__(self, packed):
        super().__init__()
        self.packed = packed

    def forward(self, p0: torch.Tensor, p1: torch.Tensor, p2: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        out = self.packed(p0, p1, p2)
        return out[:, 0, 2:3], out[:, :, 0:2]

class Stream(torch.nn.Module):
    """One raw frame at a time, Nx4 or 1xNx4 (x, y, z, v), any N -> (ego speed [1], its
    sigma [1], each input point's moving probability [N]); NaN while the history is short.
    An empty frame, or reset(), starts the stream over."""
    eve_ring: List[torch.Tensor]
    mos_ring: List[torch.Tensor]
    has_mos: List[bool]

    def __init__(self, eve_enc, eve_dec, select, mos_enc, mos_dec, threshold, num_point: int, interval: int):
        super().__init__()
        self.eve_enc, self.eve_dec, self.select = eve_enc, eve_dec, select
        self.mos_enc, self.mos_dec, self.threshold = mos_enc, mos_dec, threshold
        self.num_point = num_point
        self.interval = interval
        self.eve_ring, self.mos_ring, self.has_mos = [], [], []

    @torch.jit.export
    def reset(self):
        self.eve_ring.clear()
        self.mos_ring.clear()
        self.has_mos.clear()

    def forward(self, frame: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        p = frame.reshape(-1, 4).to(torch.float32)
        n = p.size(0)
        nan = torch.full([1], float("nan"))
        if n == 0:
            self.reset()
            return nan, nan, torch.zeros([0])
        slots = torch.div(torch.arange(self.num_point) * n, self.num_point, rounding_mode="floor")
        sample = p.index_select(0, slots).unsqueeze(0)
        e = self.eve_enc(sample)
        speed, sigma, prob = nan, nan, torch.full([n], float("nan"))
        m = torch.zeros([0])
        have_m = len(self.eve_ring) == self.interval
        if have_m:
            out = self.select(p.unsqueeze(0), self.eve_dec(e, self.eve_ring[0]))
            speed = out[0, 0:1]
            if out.size(1) > 2:
                sigma = out[0, 2:3]
            m = self.mos_enc(sample, out, p.unsqueeze(0))
            if self.has_mos[0]:
                # Each point takes its nearest sampled point's moving logit, with that
                # point's threshold logit swapped for its own (src/predict/stream.rs).
                logits = self.mos_dec(m, self.mos_ring[0])[0]
                s = sample[0]
                dx = p[:, 0].unsqueeze(1) - s[:, 0].unsqueeze(0)
                dy = p[:, 1].unsqueeze(1) - s[:, 1].unsqueeze(0)
                dz = p[:, 2].unsqueeze(1) - s[:, 2].unsqueeze(0)
                near = (dx * dx + dy * dy + dz * dz).argmin(1)
                own = self.threshold(p.unsqueeze(0), out)[0]
                moving = (logits[:, 1] - logits[:, 0])[near] - own[slots[near]] + own
                prob = torch.sigmoid(moving)
            self.eve_ring.pop(0)
            self.mos_ring.pop(0)
            self.has_mos.pop(0)
        self.eve_ring.append(e)
        self.mos_ring.append(m)
        self.has_mos.append(have_m)
        return speed, sigma, prob

def piece(name):
    return torch.jit.load(os.path.join(stage, name))

def save(module, name):
    # Serialised in memory, then written: torch's file writer ends the process in
    # std::terminate when a write fails (a full disk), where Python's write raises.
    buffer = io.BytesIO()
    torch.jit.save(module, buffer, _extra_files={"radarmoseve.json": meta})
    path = os.path.join(stage, name)
    try:
        with open(path, "wb") as f:
            f.write(buffer.getvalue())
    except OSError as e:
        sys.exit(f"cannot write {path}: {e.strerror}")

save(torch.jit.script(MosEve(piece("moseve-packed.pt"))), "moseve.pt")
pieces = [piece(f"stream_{n}.pt") for n in ("eve_encode", "eve_decode", "select", "mos_encode", "mos_decode", "threshold")]
save(torch.jit.script(Stream(*pieces, cfg["num_point"], cfg["frame_interval"])), "stream.pt")
for name in sorted(os.listdir(stage)):
    if name.endswith(".pt") and name not in ("moseve-packed.pt", "moseve.pt", "stream.pt"):
        save(torch.jit.load(os.path.join(stage, name)), name)
