//! The CPU backends: work split over threads by batch element and query block, each block
//! run by the pure-Rust kernels below or by the C++ kernels of `ffi/`.

use super::NeighbourBackend;
use super::{native, Columns};

/// Queries per work item: enough to amortise a thread hand-off.
const QUERY_BLOCK: usize = 64;

/// As many threads as libtorch's intra-op pool (`num_threads`, or OMP_NUM_THREADS as
/// torchrun sets it), so that ranks sharing a machine do not oversubscribe its cores.
fn threads() -> usize {
    tch::get_num_threads().max(1) as usize
}

#[inline]
pub(crate) fn sq_dist(a: &[f32], b: &[f32]) -> f32 {
    let dx = a[0] - b[0];
    let dy = a[1] - b[1];
    let dz = a[2] - b[2];
    dx * dx + dy * dy + dz * dz
}

/// Runs `block(batch, first_query, out_rows)` over every (batch element, query block),
/// spread over the available threads. `out` holds `b * nq` rows of `width` indices.
fn par_blocks(out: &mut [i64], nq: usize, width: usize, block: impl Fn(usize, usize, &mut [i64]) + Sync) {
    if width == 0 || nq == 0 {
        return;
    }
    let mut items: Vec<(usize, usize, &mut [i64])> = Vec::new();
    for (b, rows) in out.chunks_mut(nq * width).enumerate() {
        for (j, chunk) in rows.chunks_mut(QUERY_BLOCK * width).enumerate() {
            items.push((b, j * QUERY_BLOCK, chunk));
        }
    }
    let n_threads = threads().min(items.len()).max(1);
    if n_threads == 1 {
        items.into_iter().for_each(|(b, q0, chunk)| block(b, q0, chunk));
        return;
    }
    // On libtorch's own threads where the shim is built: threads of our own would compete
    // for the cores with the pool's, which spin a while after each op (a paper-size
    // stream frame spent 25 ms outside its ops this way, 9 ms with OMP_WAIT_POLICY=passive).
    if crate::ops::FUSED {
        let items: Vec<_> = items.into_iter().map(std::sync::Mutex::new).collect();
        let ran = crate::ops::parallel_for(items.len(), 1, &|i| {
            let mut item = items[i].lock().expect("each block is taken once");
            let (b, q0, chunk) = &mut *item;
            block(*b, *q0, chunk)
        });
        assert!(ran, "the intra-op pool refused the neighbour search");
        return;
    }
    let mut buckets: Vec<Vec<(usize, usize, &mut [i64])>> = (0..n_threads).map(|_| Vec::new()).collect();
    for (i, item) in items.into_iter().enumerate() {
        buckets[i % n_threads].push(item);
    }
    std::thread::scope(|scope| {
        for bucket in buckets {
            let block = &block;
            scope.spawn(move || bucket.into_iter().for_each(|(b, q0, chunk)| block(b, q0, chunk)));
        }
    });
}

/// Host copies of a batch of query clouds (`b×nq×3`) and point clouds (`b×m×3`).
pub struct Clouds<'a> {
    pub q: &'a [f32],
    pub p: &'a [f32],
    pub b: usize,
    pub nq: usize,
    pub m: usize,
}

impl Clouds<'_> {
    /// Runs `kernel(queries, points, rows)` over every query block and returns the `b·nq`
    /// rows of `width` indices it fills.
    fn query_blocks(&self, width: usize, kernel: impl Fn(&[f32], &[f32], &mut [i64]) + Sync) -> Vec<i64> {
        let (nq, m) = (self.nq, self.m);
        let mut out = vec![0i64; self.b * nq * width];
        par_blocks(&mut out, nq, width, |bi, q0, rows| {
            let queries = &self.q[(bi * nq + q0) * 3..(bi * nq + q0 + rows.len() / width) * 3];
            kernel(queries, &self.p[bi * m * 3..(bi + 1) * m * 3], rows)
        });
        out
    }

    pub fn sorted_columns(&self, backend: NeighbourBackend, cols: Columns) -> Vec<i64> {
        self.query_blocks(cols.width(self.m as i64) as usize, |queries, points, rows| match backend {
            NeighbourBackend::Native => native::sorted_columns(queries, points, cols, rows),
            _ => rust_sorted_columns(queries, points, cols, rows),
        })
    }

    pub fn ball_query(&self, backend: NeighbourBackend, r2: f32, k: usize) -> Vec<i64> {
        self.query_blocks(k, |queries, points, rows| match backend {
            NeighbourBackend::Native => native::ball_query(queries, points, r2, k, rows),
            _ => rust_ball_query(queries, points, r2, k, rows),
        })
    }
}

pub fn fps(backend: NeighbourBackend, xyz: &[f32], b: i64, n: i64, s: i64, starts: &[i64]) -> Vec<i64> {
    let (n, s) = (n as usize, s as usize);
    let mut out = vec![0i64; b as usize * s];
    // One work item per batch element: FPS is sequential within a cloud.
    par_blocks(&mut out, 1, s, |bi, _, picks| {
        let cloud = &xyz[bi * n * 3..(bi + 1) * n * 3];
        match backend {
            NeighbourBackend::Native => native::fps(cloud, starts[bi], picks),
            _ => rust_fps(cloud, starts[bi] as usize, picks),
        }
    });
    out
}

fn rust_sorted_columns(queries: &[f32], points: &[f32], cols: Columns, out: &mut [i64]) {
    let m = points.len() / 3;
    let keep = m.min(cols.limit as usize);
    let width = cols.width(m as i64) as usize;
    let mut d = vec![0f32; m];
    let mut order: Vec<u32> = Vec::with_capacity(m);
    for (qi, row) in queries.chunks_exact(3).zip(out.chunks_exact_mut(width)) {
        for (dj, pj) in d.iter_mut().zip(points.chunks_exact(3)) {
            *dj = sq_dist(qi, pj);
        }
        order.clear();
        order.extend(0..m as u32);
        let cmp = |a: &u32, b: &u32| d[*a as usize].total_cmp(&d[*b as usize]).then(a.cmp(b));
        if keep < m {
            order.select_nth_unstable_by(keep, cmp);
        }
        order[..keep].sort_unstable_by(cmp);
        for (c, slot) in row.iter_mut().enumerate() {
            *slot = order[c * cols.step as usize] as i64;
        }
    }
}

fn rust_ball_query(queries: &[f32], points: &[f32], r2: f32, k: usize, out: &mut [i64]) {
    for (qi, row) in queries.chunks_exact(3).zip(out.chunks_exact_mut(k)) {
        let mut found = 0;
        for (j, pj) in points.chunks_exact(3).enumerate() {
            if found == k {
                break;
            }
            if sq_dist(qi, pj) <= r2 {
                row[found] = j as i64;
                found += 1;
            }
        }
        let fill = if found > 0 { row[0] } else { 0 };
        row[found..].fill(fill);
    }
}

fn rust_fps(cloud: &[f32], start: usize, picks: &mut [i64]) {
    let mut dist = vec![1e10f32; cloud.len() / 3];
    let mut far = start;
    for slot in picks.iter_mut() {
        *slot = far as i64;
        let centre = &cloud[far * 3..far * 3 + 3];
        let (mut best, mut best_d) = (0, -1.0f32);
        for (j, (dj, pj)) in dist.iter_mut().zip(cloud.chunks_exact(3)).enumerate() {
            *dj = dj.min(sq_dist(pj, centre));
            if *dj > best_d {
                best_d = *dj;
                best = j;
            }
        }
        far = best;
    }
}
