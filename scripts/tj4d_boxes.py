"""Which points of the TJ4DRadSet sample move, by the sample's own evidence: its KITTI
boxes and the compensated Doppler inside them, against what `radarmoseve infer` called
moving (scripts/tj4d_boxes.sh runs both).

A box *moves* where the median |v'| of its points exceeds the threshold, v' being each
point's Doppler compensated with the frame's predicted ego speed (the speed `infer`
wrote), as the threshold row compensates. That rule shares the threshold's input, so the
threshold agrees with it more by construction than the network can; what the boxes add
is where the objects are: a point inside a moving box is a mover, a point outside every
box is background, whatever its Doppler.

    python scripts/tj4d_boxes.py --infer OUT --data TJ4D_DIR --threshold 0.6 [--margin 0.3]
"""
import argparse
import pathlib

import numpy as np


def calib(path):
    """Tr_velo_to_cam (3×4) of a KITTI calibration file."""
    for line in path.read_text().splitlines():
        if line.startswith("Tr_velo_to_cam:"):
            return np.array([float(v) for v in line.split()[1:13]]).reshape(3, 4)
    raise SystemExit(f"{path}: no Tr_velo_to_cam line")


def boxes(path):
    """(type, h, w, l, x, y, z, ry) of each KITTI label line, camera coordinates."""
    out = []
    for i, line in enumerate(path.read_text().splitlines()):
        f = line.split()
        if len(f) < 15:
            raise SystemExit(f"{path}:{i + 1}: {len(f)} fields, a KITTI label has 15")
        out.append((f[0], *map(float, f[8:15])))
    return out


def frame(path):
    """The predicted ego speed of an infer frame file and its points (x y z v p_moving)."""
    lines = path.read_text().splitlines()
    head = lines[0]
    speed = float(head.split("predicted ego speed ")[1].split()[0])
    pts = np.array([[float(v) for v in l.split()[:5]] for l in lines[1:]]).reshape(-1, 5)
    return speed, pts


def inside(cam, box, margin):
    """Which camera-frame points lie in the box, grown by `margin` metres on each side."""
    _, h, w, l, x, y, z, ry = box
    d = cam - np.array([x, y, z])
    c, s = np.cos(ry), np.sin(ry)
    # KITTI's box: R(ry) about the camera's y (down) axis, bottom centre at (x, y, z).
    along, across = c * d[:, 0] - s * d[:, 2], s * d[:, 0] + c * d[:, 2]
    return (np.abs(along) <= l / 2 + margin) & (np.abs(across) <= w / 2 + margin) & \
        (d[:, 1] <= margin) & (d[:, 1] >= -h - margin)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--infer", required=True, type=pathlib.Path)
    ap.add_argument("--data", required=True, type=pathlib.Path)
    ap.add_argument("--threshold", type=float, required=True)
    ap.add_argument("--margin", type=float, default=0.3)
    a = ap.parse_args()
    root = a.data / "training"
    totals = dict(points=0, net=0, thr=0, in_moving=0, net_in_moving=0, thr_in_moving=0, net_outside=0,
                  thr_outside=0, in_any=0, boxes=0, moving_boxes=0, frames=0)
    for path in sorted((a.infer / "frames").glob("*.txt")):
        speed, pts = frame(path)
        stem = path.stem
        tr = calib(root / "calib" / f"{stem}.txt")
        # infer writes the project's axes (x right, y forward); the radar's are x forward, y left.
        radar = np.stack([pts[:, 1], -pts[:, 0], pts[:, 2], np.ones(len(pts))], 1)
        cam = radar @ tr.T
        xy = np.maximum(np.hypot(pts[:, 0], pts[:, 1]), 1e-3)
        vc = pts[:, 3] + speed * pts[:, 1] / xy
        net, thr = pts[:, 4] > 0.5, np.abs(vc) > a.threshold
        moving, anybox = np.zeros(len(pts), bool), np.zeros(len(pts), bool)
        for b in boxes(root / "label_2" / f"{stem}.txt"):
            m = inside(cam, b, a.margin)
            anybox |= m
            totals["boxes"] += 1
            if m.sum() >= 2 and np.median(np.abs(vc[m])) > a.threshold:
                moving |= m
                totals["moving_boxes"] += 1
        totals["frames"] += 1
        totals["points"] += len(pts)
        totals["net"] += net.sum()
        totals["thr"] += thr.sum()
        totals["in_moving"] += moving.sum()
        totals["in_any"] += anybox.sum()
        totals["net_in_moving"] += (net & moving).sum()
        totals["thr_in_moving"] += (thr & moving).sum()
        totals["net_outside"] += (net & ~anybox).sum()
        totals["thr_outside"] += (thr & ~anybox).sum()
    t = totals
    if t["frames"] == 0:
        raise SystemExit(f"{a.infer / 'frames'}: no frame files")
    pct = lambda n, d: f"{100 * n / d:.2f} %" if d else "–"
    print(f"{t['frames']} frames, {t['points']} points; {t['boxes']} boxes, {t['moving_boxes']} of them moving "
          f"(median |v'| above {a.threshold} m/s, boxes grown by {a.margin} m); {pct(t['in_any'], t['points'])} "
          f"of the points in a box, {pct(t['in_moving'], t['points'])} in a moving one\n")
    print("| method | points called moving | of the points in moving boxes, called moving | "
          "of the points called moving, outside every box |")
    print("|---|---|---|---|")
    for name, k in [("learned MOS (p > 0.5)", "net"), (f"abs(v') > {a.threshold} m/s, the same speed", "thr")]:
        print(f"| {name} | {pct(t[k], t['points'])} | {pct(t[k + '_in_moving'], t['in_moving'])} | "
              f"{pct(t[k + '_outside'], t[k])} |")


if __name__ == "__main__":
    main()
