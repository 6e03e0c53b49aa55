//! The `torch` backend: only libtorch ops, so it runs on any device and traces into
//! TorchScript. Index ranges and fill values derive from the inputs (`ones_like`, …) rather
//! than from tensors created on a named device, so that a graph traced on the CPU also
//! runs on CUDA.

use super::Columns;
use tch::{Kind, Tensor};

pub fn square_distance(q: &Tensor, p: &Tensor) -> Tensor {
    let diff = |c: i64| q.select(2, c).unsqueeze(2) - p.select(2, c).unsqueeze(1);
    let (dx, dy, dz) = (diff(0), diff(1), diff(2));
    &dx * &dx + &dy * &dy + &dz * &dz
}

/// The stable sort keeps the reference's tie rule (the lower column first). A partial
/// selection (`topk`) has none; an exact one from a unique (distance bits, column) key
/// needs a bit cast, which libtorch's tracer cannot record (`view(dtype)`).
pub fn sorted_columns(q: &Tensor, p: &Tensor, cols: Columns) -> Tensor {
    let m = p.size()[1];
    let keep = m.min(cols.limit);
    let (_, order) = square_distance(q, p).sort_stable(true, -1, false);
    order.narrow(-1, 0, keep).slice(-1, 0, keep, cols.step)
}

pub fn ball_query(q: &Tensor, p: &Tensor, r2: f32, k: i64) -> Tensor {
    let (b, nq, _) = q.size3().unwrap();
    let m = p.size()[1];
    let d = square_distance(q, p);
    let outside = d.gt(r2 as f64);
    // 0, 1, …, m − 1 along the last axis.
    let candidates = d.ones_like().to_kind(Kind::Int64).cumsum(-1, Kind::Int64) - 1;
    let candidates = candidates.masked_fill(&outside, m);
    // The k smallest candidates, ascending: indices are unique below m, so the partial
    // selection needs no tie rule.
    let (kept, _) = candidates.topk(k.min(m), -1, false, true);
    let first = kept.narrow(-1, 0, 1);
    let kept = if k > m { Tensor::cat(&[kept.shallow_clone(), first.expand([b, nq, k - m], false)], -1) } else { kept };
    // An empty ball (a cross query) falls back to index 0, as the CPU backends do.
    let first = first.where_self(&first.ne(m), &first.zeros_like());
    kept.where_self(&kept.ne(m), &first.expand([b, nq, k], false))
}

/// Farthest point sampling as libtorch ops. Each step is a few ops on the batch: small
/// clouds read each pick's distances from a B×N×N matrix computed once (3 ops a step),
/// large ones compute them anew (about 20 ops a step, N floats of memory).
pub fn fps(xyz: &Tensor, s: i64, starts: &[i64]) -> Tensor {
    let (b, n, _) = xyz.size3().unwrap();
    let first_coord = xyz.select(-1, 0);
    let mut dist = first_coord.ones_like() * 1e10;
    let mut far = if starts.iter().all(|&i| i == 0) {
        first_coord.select(-1, 0).zeros_like().to_kind(Kind::Int64)
    } else {
        Tensor::from_slice(starts).to_device(xyz.device())
    };
    // The matrix holds exactly the values the per-step distances would: the same products
    // summed in the same order, and (a − c)² = (c − a)², so a row is the pick's column.
    let matrix = (b * n * n <= FPS_MATRIX_MAX).then(|| square_distance(xyz, xyz));
    let distances_to = |far: &Tensor| match &matrix {
        Some(m) => m.gather(1, &far.view([b, 1, 1]).expand([b, 1, n], false), false).squeeze_dim(1),
        None => {
            let centre = xyz.gather(1, &far.view([b, 1, 1]).expand([b, 1, 3], false), false);
            square_distance(xyz, &centre).squeeze_dim(-1)
        }
    };
    let mut picks = Vec::with_capacity(s as usize);
    for _ in 0..s {
        dist = dist.minimum(&distances_to(&far));
        picks.push(far);
        far = dist.argmax(-1, false);
    }
    Tensor::stack(&picks, 1)
}

/// The most distance-matrix entries FPS keeps (64 MiB of float32): a paper-size batch of
/// 4 × 512 points takes 1 M.
const FPS_MATRIX_MAX: i64 = 16 << 20;
