//! The paper's classical baselines (Tables 1–2; docs/reference.md) besides RANSAC (which
//! lives with the rest of the Doppler maths in `egomotion`): MOS by a threshold on the
//! compensated velocity, the same propagated over objects, and ICP on the points' positions.

/// MOS baseline: moving where the compensated |v'| exceeds `threshold`.
pub fn threshold_moving(compensated_v: &[f32], threshold: f64) -> Vec<i64> {
    compensated_v.iter().map(|v| (v.abs() as f64 > threshold) as i64).collect()
}

/// Object-level propagation of per-point labels: the points join into clusters by single
/// linkage (two points within `radius` m in x, y and z share one), and every point of a
/// cluster gets the label most of its points have, moving where more than half are. Labels
/// are per object, so a point of a moving car whose Doppler happens to be small (seen
/// from the side) follows the rest of the car.
pub fn propagate_over_clusters(points: &[[f32; 4]], moving: &[i64], radius: f64) -> Vec<i64> {
    assert_eq!(points.len(), moving.len());
    let roots = clusters(points, radius);
    let mut votes = vec![(0usize, 0usize); points.len()];
    for (&r, &m) in roots.iter().zip(moving) {
        votes[r].0 += (m == 1) as usize;
        votes[r].1 += 1;
    }
    roots.iter().map(|&r| (2 * votes[r].0 > votes[r].1) as i64).collect()
}

/// The objects among `points` by single linkage: two points within `radius` m of each
/// other in x, y and z are one object. Each point's object is named by one of its points
/// (the same index for every point of it).
pub fn clusters(points: &[[f32; 4]], radius: f64) -> Vec<usize> {
    let mut parent: Vec<usize> = (0..points.len()).collect();
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    let r2 = radius * radius;
    for i in 0..points.len() {
        for j in i + 1..points.len() {
            let d2: f64 = (0..3).map(|k| (points[i][k] as f64 - points[j][k] as f64).powi(2)).sum();
            if d2 <= r2 {
                let (a, b) = (root(&mut parent, i), root(&mut parent, j));
                parent[a] = b;
            }
        }
    }
    (0..points.len()).map(|i| root(&mut parent, i)).collect()
}

/// Point-to-point ICP in the XY plane aligning the current frame onto the previous one.
#[derive(Debug, Clone, PartialEq)]
pub struct IcpFit {
    /// Rotation (rad) and translation (m) taking current-frame points into the previous frame.
    pub angle: f64,
    pub translation: [f64; 2],
    /// Distance of each current point to its nearest previous point after alignment.
    pub residuals: Vec<f64>,
}

impl IcpFit {
    /// Forward speed over `dt` seconds: static points seen from a sensor that moved d
    /// forward sit d closer, so the alignment shifts them forward by d.
    pub fn forward_speed(&self, dt: f64) -> f64 {
        self.translation[1] / dt
    }
}

/// A current-frame point and its nearest previous-frame point.
type Match = ([f64; 2], [f64; 2]);

fn nearest(p: [f64; 2], cloud: &[[f64; 2]]) -> (usize, f64) {
    cloud
        .iter()
        .enumerate()
        .map(|(j, q)| (j, (p[0] - q[0]).hypot(p[1] - q[1])))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .expect("a non-empty cloud")
}

/// ICP with pairs farther than `max_distance` rejected; the closed-form 2-D rigid fit per
/// iteration. `None` when too few pairs remain.
pub fn icp(cur: &[[f32; 4]], prev: &[[f32; 4]], iterations: usize, max_distance: f64) -> Option<IcpFit> {
    let xy = |c: &[[f32; 4]]| c.iter().map(|p| [p[0] as f64, p[1] as f64]).collect::<Vec<_>>();
    let (src, dst) = (xy(cur), xy(prev));
    if src.len() < 3 || dst.len() < 3 {
        return None;
    }
    let (mut angle, mut t) = (0.0f64, [0.0f64; 2]);
    let apply = |p: [f64; 2], a: f64, t: [f64; 2]| {
        [a.cos() * p[0] - a.sin() * p[1] + t[0], a.sin() * p[0] + a.cos() * p[1] + t[1]]
    };
    for _ in 0..iterations {
        let pairs: Vec<Match> = src
            .iter()
            .filter_map(|&p| {
                let (j, d) = nearest(apply(p, angle, t), &dst);
                (d < max_distance).then_some((p, dst[j]))
            })
            .collect();
        if pairs.len() < 3 {
            return None;
        }
        let n = pairs.len() as f64;
        let mean = |f: &dyn Fn(&Match) -> [f64; 2]| {
            pairs.iter().map(f).fold([0.0, 0.0], |a, b| [a[0] + b[0] / n, a[1] + b[1] / n])
        };
        let (ms, md) = (mean(&|p| p.0), mean(&|p| p.1));
        let (mut sxx, mut sxy) = (0.0, 0.0);
        for (s, d) in &pairs {
            let (a, b) = ([s[0] - ms[0], s[1] - ms[1]], [d[0] - md[0], d[1] - md[1]]);
            sxx += a[0] * b[0] + a[1] * b[1];
            sxy += a[0] * b[1] - a[1] * b[0];
        }
        angle = sxy.atan2(sxx);
        let r = apply(ms, angle, [0.0, 0.0]);
        t = [md[0] - r[0], md[1] - r[1]];
    }
    let residuals = src.iter().map(|&p| nearest(apply(p, angle, t), &dst).1).collect();
    Some(IcpFit { angle, translation: t, residuals })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cluster_takes_the_label_most_of_its_points_have() {
        // A car of four points, three over the threshold; a wall of three points, one
        // over it (clutter); a lone point over it.
        let p = |x: f32, y: f32| [x, y, 0.0, 0.0];
        let points = [
            p(0.0, 10.0),
            p(0.5, 10.0),
            p(1.0, 10.0),
            p(1.5, 10.0),
            p(20.0, 5.0),
            p(20.0, 5.8),
            p(20.0, 6.6),
            p(-30.0, 30.0),
        ];
        let moving = [1, 0, 1, 1, 0, 1, 0, 1];
        assert_eq!(propagate_over_clusters(&points, &moving, 1.0), [1, 1, 1, 1, 0, 0, 0, 1]);
        // Below the points' spacing every point is its own cluster: the labels stay.
        assert_eq!(propagate_over_clusters(&points, &moving, 0.1), moving);
        // A tie is not a majority.
        assert_eq!(propagate_over_clusters(&points[..2], &moving[..2], 1.0), [0, 0]);
    }
}
