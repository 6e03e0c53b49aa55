//! The three neighbour backends agree with each other and with brute-force definitions,
//! on random clouds, on clouds full of exact duplicates and on the edge cases.

mod common;

use radarmoseve::neighbours::NeighbourSearch;
use radarmoseve::neighbours::{FpsStart, NeighbourBackend};
use radarmoseve::rng::Rng;
use tch::{Kind, Tensor};

fn search(b: NeighbourBackend) -> NeighbourSearch {
    NeighbourSearch::new(b, FpsStart::First)
}

/// Radar-like clouds: x ±20, y 1–50, z ±2 metres.
fn cloud(b: i64, n: i64, seed: i64) -> Tensor {
    // The project's own generator: tests run in parallel threads and share torch's RNG.
    let mut rng = Rng::new(seed as u64);
    let v: Vec<f32> = (0..b * n)
        .flat_map(|_| [rng.uniform(-20.0, 20.0) as f32, rng.uniform(1.0, 50.0) as f32, rng.uniform(-2.0, 2.0) as f32])
        .collect();
    Tensor::from_slice(&v).view([b, n, 3])
}

/// A cloud resampled with replacement from a few distinct points: exact ties everywhere.
fn duplicated(b: i64, n: i64, distinct: i64, seed: i64) -> Tensor {
    let base = cloud(b, distinct, seed) * 0.05; // small, so that the 2 m balls hold many
    let mut rng = Rng::new(seed as u64 + 1000);
    let idx: Vec<i64> = (0..b * n).map(|_| rng.below(distinct as usize) as i64).collect();
    radarmoseve::ops::gather(&base, &Tensor::from_slice(&idx).view([b, n]))
}

fn rows(t: &Tensor) -> Vec<Vec<Vec<i64>>> {
    let (b, q, k) = t.size3().unwrap();
    let flat = Vec::<i64>::try_from(t.flatten(0, -1)).unwrap();
    (0..b as usize)
        .map(|bi| {
            (0..q as usize).map(|qi| flat[(bi * q as usize + qi) * k as usize..][..k as usize].to_vec()).collect()
        })
        .collect()
}

fn points(t: &Tensor) -> Vec<Vec<[f32; 3]>> {
    let (b, n, _) = t.size3().unwrap();
    let flat = Vec::<f32>::try_from(t.contiguous().flatten(0, -1)).unwrap();
    (0..b as usize)
        .map(|bi| {
            (0..n as usize)
                .map(|j| {
                    let o = (bi * n as usize + j) * 3;
                    [flat[o], flat[o + 1], flat[o + 2]]
                })
                .collect()
        })
        .collect()
}

fn d2(a: [f32; 3], b: [f32; 3]) -> f32 {
    let (dx, dy, dz) = (a[0] - b[0], a[1] - b[1], a[2] - b[2]);
    dx * dx + dy * dy + dz * dz
}

/// `row(query, candidates)` for every query of every batch element.
fn per_query(q: &Tensor, p: &Tensor, row: impl Fn([f32; 3], &[[f32; 3]]) -> Vec<i64>) -> Vec<Vec<Vec<i64>>> {
    let (qs, ps) = (points(q), points(p));
    qs.iter().zip(&ps).map(|(qb, pb)| qb.iter().map(|qi| row(*qi, pb)).collect()).collect()
}

/// The definition: sort all candidates by (distance, index), keep columns 0, step, … < limit.
fn brute_sorted(q: &Tensor, p: &Tensor, limit: usize, step: usize) -> Vec<Vec<Vec<i64>>> {
    per_query(q, p, |qi, pb| {
        let mut order: Vec<usize> = (0..pb.len()).collect();
        order.sort_by(|&a, &b| d2(qi, pb[a]).total_cmp(&d2(qi, pb[b])).then(a.cmp(&b)));
        order.into_iter().take(limit).step_by(step).map(|j| j as i64).collect()
    })
}

/// The definition: the first k indices within the radius, padded with the first.
fn brute_ball(q: &Tensor, p: &Tensor, r: f64, k: usize) -> Vec<Vec<Vec<i64>>> {
    let r2 = (r * r) as f32;
    per_query(q, p, |qi, pb| {
        let mut inside: Vec<i64> = (0..pb.len()).filter(|&j| d2(qi, pb[j]) <= r2).map(|j| j as i64).take(k).collect();
        let fill = inside.first().copied().unwrap_or(0);
        inside.resize(k, fill);
        inside
    })
}

fn brute_fps(x: &Tensor, s: usize) -> Vec<Vec<i64>> {
    points(x)
        .iter()
        .map(|c| {
            let mut dist = vec![1e10f32; c.len()];
            let mut far = 0;
            let mut picks = Vec::new();
            for _ in 0..s {
                picks.push(far as i64);
                for j in 0..c.len() {
                    dist[j] = dist[j].min(d2(c[j], c[far]));
                }
                // first maximum
                far = (0..c.len()).fold(0, |best, j| if dist[j] > dist[best] { j } else { best });
            }
            picks
        })
        .collect()
}

fn check_all(q: &Tensor, p: &Tensor, k: i64, label: &str) {
    let m = p.size()[1] as usize;
    for backend in common::backends() {
        let nb = search(backend);
        let knn = nb.knn(q, p, k);
        assert_eq!(rows(&knn), brute_sorted(q, p, k as usize, 1), "{label}: {backend:?} knn");
        assert_eq!(knn.size()[2], (k as usize).min(m) as i64);
        let dil = nb.dilated_knn(q, p, k);
        assert_eq!(rows(&dil), brute_sorted(q, p, 2 * k as usize, 2), "{label}: {backend:?} dilated knn");
        assert_eq!(dil.size()[2], ((2 * k as usize).min(m)).div_ceil(2) as i64);
        let ball = nb.ball_query(q, p, 2.0, k);
        assert_eq!(rows(&ball), brute_ball(q, p, 2.0, k as usize), "{label}: {backend:?} ball query");
        assert_eq!(ball.kind(), Kind::Int64);
    }
}

#[test]
fn backends_match_brute_force_on_random_clouds() {
    let p = cloud(2, 300, 1);
    check_all(&p, &p, 16, "random self");
    let q = cloud(2, 70, 2);
    check_all(&q, &p, 16, "random cross");
}

#[test]
fn backends_match_brute_force_on_duplicates() {
    // 512 samples of 40 distinct points: every distance ties with many others.
    let p = duplicated(2, 512, 40, 3);
    check_all(&p, &p, 16, "duplicates");
    let q = duplicated(2, 128, 40, 4);
    check_all(&q, &p, 16, "duplicates cross");
}

#[test]
fn fewer_candidates_than_neighbours() {
    // M < K and K <= M < 2K, as on the coarsest level of a small model.
    for m in [1, 3, 8, 20] {
        let p = cloud(2, m, 5 + m);
        check_all(&p, &p, 16, &format!("M = {m}"));
    }
}

#[test]
fn ball_with_a_single_point_repeats_it() {
    // Points 10 m apart: each ball holds only its own centre.
    let p = Tensor::from_slice(&[0f32, 1.0, 0.0, 10.0, 1.0, 0.0, 20.0, 1.0, 0.0]).view([1, 3, 3]);
    for backend in common::backends() {
        let ball = search(backend).ball_query(&p, &p, 2.0, 4);
        assert_eq!(rows(&ball), vec![vec![vec![0; 4], vec![1; 4], vec![2; 4]]], "{backend:?}");
    }
}

#[test]
fn fps_backends_agree_and_follow_the_definition() {
    // 4200 points are past the torch backend's distance matrix: its per-step path.
    let clouds =
        [(cloud(3, 400, 7), "random"), (duplicated(3, 400, 30, 8), "duplicates"), (cloud(1, 4200, 5), "large")];
    for (x, label) in clouds {
        let want = brute_fps(&x, 100);
        for backend in common::backends() {
            let got = search(backend).fps(&x, 100);
            let got: Vec<Vec<i64>> =
                rows(&got.unsqueeze(-1)).into_iter().map(|r| r.into_iter().flatten().collect()).collect();
            assert_eq!(got, want, "{label}: {backend:?} fps");
        }
    }
}

#[test]
fn auto_runs_the_kernels_on_the_cpu_and_libtorch_ops_elsewhere() {
    let auto = search(NeighbourBackend::Auto);
    let kernels =
        if radarmoseve::neighbours::NATIVE_AVAILABLE { NeighbourBackend::Native } else { NeighbourBackend::Rust };
    assert_eq!(auto.effective_backend(tch::Device::Cpu), kernels);
    assert_eq!(auto.effective_backend(tch::Device::Cuda(0)), NeighbourBackend::Torch);
    assert_eq!(auto.effective_backend(tch::Device::Mps), NeighbourBackend::Torch);
    assert_eq!(search(NeighbourBackend::Torch).effective_backend(tch::Device::Cpu), NeighbourBackend::Torch);
}

#[test]
fn fps_random_start_differs_between_calls_and_is_seeded() {
    let x = cloud(4, 200, 9);
    let nb = NeighbourSearch::new(NeighbourBackend::Rust, FpsStart::Random);
    tch::manual_seed(11);
    let a = nb.fps(&x, 10);
    let b = nb.fps(&x, 10);
    tch::manual_seed(11);
    let a2 = nb.fps(&x, 10);
    assert!(a.equal(&a2), "the same seed gives the same starts");
    assert!(!a.equal(&b), "each call draws new starts");
    // Every sample is a distinct point.
    for row in rows(&a.unsqueeze(-1)) {
        let mut ids: Vec<i64> = row.into_iter().flatten().collect();
        ids.sort();
        ids.dedup();
        assert_eq!(ids.len(), 10);
    }
}
