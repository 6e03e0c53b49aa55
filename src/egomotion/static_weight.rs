//! The Doppler-fit head's static weights as MOS's input (`model.mos_static_weight`): how
//! much the learned ego motion relied on each point being static. The head weighs the
//! points it sampled; MOS samples its own, so each of MOS's points takes the weight of the
//! points the head weighed nearest to it.

use tch::Tensor;

/// The weight above which MOS's input is clipped: the head's weights average 1 over a
/// frame, and a point already ten times the average needs no finer scale.
const CLIP: f64 = 10.0;

/// The static weight of each of `points` (x, y, z first), from the points the head weighed
/// `weighed` (x, y, z, weight): the mean weight of those nearest to it. A point the head
/// weighed gets its own weight, averaged over its copies (the head's weights of one point
/// differ between samples of the frame, never within one); another point that of its
/// nearest weighed neighbour. NaN where the head weighed none.
pub fn static_weights_at<P: AsRef<[f32]>>(points: &[P], weighed: &[[f32; 4]]) -> Vec<f32> {
    points
        .iter()
        .map(|p| {
            let p = p.as_ref();
            // One pass: the nearest distance so far, and the weights' sum and count at it.
            let (_, sum, n) = weighed.iter().fold((f32::INFINITY, 0.0f64, 0u32), |(best, sum, n), w| {
                let d2 = (0..3).map(|k| (w[k] - p[k]).powi(2)).sum::<f32>();
                match d2.partial_cmp(&best) {
                    Some(std::cmp::Ordering::Less) => (d2, w[3] as f64, 1),
                    Some(std::cmp::Ordering::Equal) => (best, sum + w[3] as f64, n + 1),
                    _ => (best, sum, n),
                }
            });
            if n == 0 {
                f32::NAN
            } else {
                (sum / n as f64) as f32
            }
        })
        .collect()
}

/// The static weights `B×N` as MOS's input column `B×N×1`, clipped to [0, `CLIP`].
pub fn static_weight_input(weights: &Tensor) -> Tensor {
    weights.clamp(0.0, CLIP).unsqueeze(-1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_point_takes_the_weight_of_the_points_the_head_weighed_nearest_to_it() {
        // The head weighed point A twice (two samples, 1.5 and 0.5), B once (0.0).
        let weighed = [[0.0, 10.0, 0.0, 1.5], [0.0, 10.0, 0.0, 0.5], [5.0, 5.0, 1.0, 0.0]];
        // A itself, B itself, and a point the head did not sample, nearer to B than A.
        let points = [[0.0f32, 10.0, 0.0, -3.0], [5.0, 5.0, 1.0, 2.0], [4.0, 5.5, 1.0, 0.0]];
        assert_eq!(static_weights_at(&points, &weighed), vec![1.0, 0.0, 0.0]);
        assert!(static_weights_at(&points[..1], &[])[0].is_nan());
        let input = static_weight_input(&Tensor::from_slice(&[-0.5f32, 2.0, 40.0]).view([1, 3]));
        assert_eq!(input.size(), [1, 3, 1]);
        assert_eq!(Vec::<f32>::try_from(input.flatten(0, -1)).unwrap(), vec![0.0, 2.0, CLIP as f32]);
    }
}
