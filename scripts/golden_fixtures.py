"""Writes tests/fixtures/golden/ from the reference golden set (the authors' PyTorch code run
once, float32 on the CPU, README beside it).

The fixtures keep every tensor the parity tests compare except the attention maps of the two
finest levels (`transformer1`, `transformers.0` and their decoder twins, B×N×K×D: 85-90 % of
the bytes). Those maps are checked through the features they weight (each block's output
0 is Σ_k softmax(map) ⊙ (v + pos), compared at the same tolerance), and the coarse levels'
maps, computed by the same code, are kept. Weights, gradients, buffers, inputs and outputs
stay float32, bit for bit.

    .venv/bin/python scripts/golden_fixtures.py SOURCE_DIR tests/fixtures/golden
"""

import sys
from pathlib import Path

from safetensors import safe_open
from safetensors.torch import save_file

# The finest levels' attention maps (tuple position 1 of these blocks).
DROPPED = ("inter.transformer1.1#", "inter.transformers.0.1#", "inter.decoder.transformers.")


def dropped(key: str) -> bool:
    return key.startswith(DROPPED) and ".1#" in key


def main(src: Path, dst: Path) -> None:
    dst.mkdir(parents=True, exist_ok=True)
    for path in sorted(src.glob("small.*.safetensors")):
        with safe_open(path, "pt") as f:
            keep = {k: f.get_tensor(k).contiguous() for k in f.keys() if not dropped(k)}
            meta = dict(f.metadata() or {})
        if "eval" in path.name:
            meta["dropped"] = " ".join(sorted(k for k in safe_open(path, "pt").keys() if dropped(k)))
        save_file(keep, str(dst / path.name), metadata=meta)
        print(f"{path.name}: {len(keep)} tensors, {(dst / path.name).stat().st_size} bytes")


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    main(Path(sys.argv[1]), Path(sys.argv[2]))
