//! Ego-motion and Doppler: a static point straight ahead of a sensor moving forward at
//! speed s has radial velocity (in the XY plane) v = −s · y / |xy|.

use crate::points::{points_to_tensor, tensor_to_points};
use serde::{Deserialize, Serialize};
use tch::Tensor;

/// A frame's ego velocity in the XY plane (m/s): forward (along y) and lateral (along x,
/// to the right). The paper compensates the forward speed alone: lateral 0.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Velocity {
    pub forward: f32,
    pub lateral: f32,
    /// (lateral, forward) σ (m/s), where the estimator gives them (the Doppler-fit head,
    /// the selection): what MOS's evidence inputs are scaled by.
    pub sigma: Option<[f32; 2]>,
}

impl Velocity {
    pub fn forward_only(forward: f32) -> Velocity {
        Velocity { forward, lateral: 0.0, sigma: None }
    }

    /// (lateral, forward), the order of the planar fits and `compensate_planar`.
    pub fn planar(self) -> [f32; 2] {
        [self.lateral, self.forward]
    }
}

/// Points closer than this to the sensor's vertical axis get no Doppler projection rather
/// than a NaN.
pub(super) const MIN_XY_NORM: f64 = 1e-6;

/// y / |xy| for `…×3` positions: how much of a forward ego speed a point's radial velocity sees.
pub fn forward_projection(xyz: &Tensor) -> Tensor {
    xyz.select(-1, 1) / xy_norm(xyz).squeeze_dim(-1).clamp_min(MIN_XY_NORM)
}

fn xy_norm(x: &Tensor) -> Tensor {
    x.narrow(-1, 0, 2).square().sum_dim_intlist(-1, true, x.kind()).sqrt()
}

/// The compensated velocity above which a point's evidence is clipped, in σ: a mover
/// already that far out needs no finer scale.
const EVIDENCE_CLIP: f64 = 10.0;

/// The ego-motion's per-point evidence, MOS's extra inputs after v' (`model.mos_evidence`):
/// for compensated points `B×N×4` (v' in the XY plane) and their frames' velocity σ `B×2`
/// (lateral, forward), `B×N×2`: each point's v' in units of the uncertainty the ego motion
/// leaves on it, v' / √(σ_r² + band²) (σ_r: the velocity's σ projected on the point's
/// direction; band: the sensor's noise floor), clipped to ±`EVIDENCE_CLIP`; and whether
/// the point is in the static set the estimate explains, |v'| < band. With `margin` (the
/// residual MOS head's, `model.mos_head: residual`), a third channel: the threshold's own
/// margin (|v'| − τ) in the same units, clipped alike, whose sign is the threshold's call.
/// With `support` (`model.mos_support`), a last channel, whether the point is
/// `supported`; and the margin of an unsupported point is made negative, so that the
/// residual head starts from the threshold that calls a lone return static. A point's
/// support comes from every point of its frame, not only from the points MOS sees: a dense
/// radar's frame is a sample, and a mover's few returns are rarely all in it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Evidence {
    pub band: f64,
    /// The threshold τ (m/s) on |v'|, where MOS takes its margin.
    pub margin: Option<f64>,
    pub support: Option<Support>,
}

/// The evidence's channels before the margin: v' in σ, and the static set.
pub const EVIDENCE_BASE_CHANNELS: i64 = 2;

impl Evidence {
    pub fn channels(&self) -> i64 {
        Evidence::channels_with(self.margin.is_some(), self.support.is_some())
    }

    /// The channels of an evidence with or without the margin and the support.
    pub fn channels_with(margin: bool, support: bool) -> i64 {
        EVIDENCE_BASE_CHANNELS + margin as i64 + support as i64
    }

    /// The evidence of `compensated` points `B×N×4`, with the frames' σ `B×2` and every
    /// point of their frames `B×M×4`, compensated alike (rows of NaN pad a frame; the
    /// points themselves where they are the whole frame), where the support comes from.
    pub fn of(&self, compensated: &Tensor, sigma: &Tensor, frame: &Tensor) -> Tensor {
        let unit = self.unit(compensated, sigma);
        let v = compensated.select(-1, 3);
        let scaled = (&v / &unit).clamp(-EVIDENCE_CLIP, EVIDENCE_CLIP);
        let in_static_set = v.abs().lt(self.band).to_kind(compensated.kind());
        let supported = self.support.map(|s| s.of(compensated, frame));
        let mut columns = vec![scaled, in_static_set];
        if let Some(threshold) = self.margin {
            let margin = threshold_margin(&v, threshold, &unit);
            columns.push(match &supported {
                Some(supported) => vetoed(&margin, supported),
                None => margin,
            });
        }
        columns.extend(supported.map(|s| s.to_kind(compensated.kind())));
        Tensor::stack(&columns, -1)
    }

    /// The margin channel of `of` alone, `B×N` (none without `margin`): the residual head's
    /// own part of each point's moving logit. The support changes only the margins of the
    /// points past τ, so it is searched for those alone: on a dense frame a few per cent
    /// of the points, where `of` searches every point's.
    pub fn margin_of(&self, compensated: &Tensor, sigma: &Tensor, frame: &Tensor) -> Option<Tensor> {
        let margin = threshold_margin(&compensated.select(-1, 3), self.margin?, &self.unit(compensated, sigma));
        let Some(support) = self.support else { return Some(margin) };
        let rows: Vec<Tensor> = (0..compensated.size()[0])
            .map(|i| {
                let m = margin.get(i);
                let past = m.gt(0.0).nonzero().squeeze_dim(-1);
                let points = compensated.get(i).index_select(0, &past).unsqueeze(0);
                let supported = support.of(&points, &frame.get(i).unsqueeze(0)).squeeze_dim(0);
                m.index_copy(0, &past, &vetoed(&m.index_select(0, &past), &supported))
            })
            .collect();
        Some(Tensor::stack(&rows, 0))
    }

    /// The uncertainty the ego motion leaves on each point's v', `B×N`: √(σ_r² + band²).
    fn unit(&self, compensated: &Tensor, sigma: &Tensor) -> Tensor {
        let b = compensated.size()[0];
        let sigma = sigma.reshape([b, 1, 2]).to_kind(compensated.kind());
        let xyz = compensated.narrow(-1, 0, 3);
        let direction = xyz.narrow(-1, 0, 2) / xy_norm(&xyz).clamp_min(MIN_XY_NORM);
        let projected = (direction * sigma).square().sum_dim_intlist(-1, false, compensated.kind());
        (projected + self.band * self.band).sqrt()
    }
}

/// The threshold's margin (|v'| − τ) in units of `unit`, clipped: its sign is the call.
fn threshold_margin(v: &Tensor, threshold: f64, unit: &Tensor) -> Tensor {
    ((v.abs() - threshold) / unit).clamp(-EVIDENCE_CLIP, EVIDENCE_CLIP)
}

/// The margin with an unsupported point's made negative: such a point is static.
fn vetoed(margin: &Tensor, supported: &Tensor) -> Tensor {
    margin.where_self(supported, &-margin.abs())
}

/// What makes a moving return real rather than a lone spurious detection: a real object
/// returns more than one point, close together and with nearly one Doppler velocity; a
/// spurious detection's random Doppler stands alone (`baselines.support_radius`,
/// `baselines.support_doppler`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Support {
    /// Another point within this (m)…
    pub radius: f64,
    /// …whose v' is within this (m/s) supports a point.
    pub doppler: f64,
}

impl Support {
    /// Whether each of the compensated points `B×N×4` has another point of its frame
    /// (`B×M×4`, compensated alike; rows of NaN are padding) within `radius` of it whose
    /// v' is within `doppler` of its own, `B×N` (bool). A copy of the point itself (the
    /// point in its frame, or repeated by the sampler) is no support.
    pub fn of(&self, compensated: &Tensor, frame: &Tensor) -> Tensor {
        let (xyz, others) = (compensated.narrow(-1, 0, 3), frame.narrow(-1, 0, 3).to_kind(compensated.kind()));
        let v = compensated.narrow(-1, 3, 1);
        let d2 = (xyz.unsqueeze(2) - others.unsqueeze(1)).square().sum_dim_intlist(-1, false, compensated.kind());
        let dv = (&v - frame.narrow(-1, 3, 1).to_kind(compensated.kind()).transpose(1, 2)).abs();
        let distinct = d2.gt(0.0).logical_or(&dv.gt(0.0));
        let near = d2.lt(self.radius * self.radius).logical_and(&dv.lt(self.doppler));
        near.logical_and(&distinct).any_dim(-1, false)
    }
}

/// Moves the radial velocity of `…×4` points into the XY plane: v ← v / cos φ with
/// cos φ = |xy| / |xyz|. Points on the sensor's vertical axis keep their v.
pub fn to_xy_plane(x: &Tensor) -> Tensor {
    let xy = xy_norm(x);
    let xyz = x.narrow(-1, 0, 3).square().sum_dim_intlist(-1, true, x.kind()).sqrt();
    let inv_cos = (&xyz / xy.clamp_min(MIN_XY_NORM)).where_self(&xy.ge(MIN_XY_NORM), &xyz.ones_like());
    Tensor::cat(&[x.narrow(-1, 0, 3), x.narrow(-1, 3, 1) * inv_cos], -1)
}

/// Velocity compensation: v' = v + ŝ · y / |xy| for points already in the XY plane
/// (`B×N×4`), with one forward speed per frame (`B` or `B×1`). Static points end near 0.
pub fn compensate(x: &Tensor, speed: &Tensor) -> Tensor {
    let b = x.size()[0];
    let s = speed.reshape([b, 1]).to_kind(x.kind());
    let v = x.select(-1, 3) + s * forward_projection(&x.narrow(-1, 0, 3));
    Tensor::cat(&[x.narrow(-1, 0, 3), v.unsqueeze(-1)], -1)
}

/// Planar velocity compensation: `compensate` with each frame's (lateral, forward)
/// velocity `B×2`, v' = v + v_f · y / |xy| + v_l · x / |xy|. With v_l = 0 it equals
/// `compensate`.
pub fn compensate_planar(x: &Tensor, velocity: &Tensor) -> Tensor {
    let b = x.size()[0];
    let velocity = velocity.reshape([b, 2]).to_kind(x.kind());
    let xyz = x.narrow(-1, 0, 3);
    let xy = xy_norm(&xyz).squeeze_dim(-1).clamp_min(MIN_XY_NORM);
    // The forward term first, in `compensate`'s order, so that a zero lateral speed
    // changes no bit.
    let forward = x.select(-1, 3) + velocity.narrow(-1, 1, 1) * (xyz.select(-1, 1) / &xy);
    let v = forward + velocity.narrow(-1, 0, 1) * (xyz.select(-1, 0) / &xy);
    Tensor::cat(&[xyz, v.unsqueeze(-1)], -1)
}

/// What a radar's Doppler velocity v is (`data.doppler`), which decides how it is moved
/// into the XY plane, where the ego motion and the compensation are planar:
/// - `radial`: the velocity along the 3-D line of sight, moved by 1/cos φ (`to_xy_plane`),
///   as the reference reads it;
/// - `horizontal`: already the horizontal component, taken as it is. A radar whose
///   elevation φ is poorly resolved fits the static world better so: 1/cos φ of a noisy
///   φ adds noise to every elevated point (`data calibrate` fits both readings).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Doppler {
    #[default]
    Radial,
    Horizontal,
}

impl Doppler {
    /// Points `…×4` with v in the XY plane.
    pub fn to_xy_plane(self, x: &Tensor) -> Tensor {
        match self {
            Doppler::Radial => to_xy_plane(x),
            Doppler::Horizontal => x.shallow_clone(),
        }
    }

    /// A frame's raw points with v in the XY plane (the baselines' input).
    pub fn xy_plane_points(self, raw: &[[f32; 4]]) -> Vec<[f32; 4]> {
        tensor_to_points(&self.to_xy_plane(&points_to_tensor(raw)))
    }

    /// The compensated velocity v' of each raw point, for a forward ego speed: the planar
    /// one with no lateral speed, which changes no bit of the forward compensation.
    pub fn compensated(self, raw: &[[f32; 4]], speed: f32) -> Vec<f32> {
        self.compensated_planar(raw, [0.0, speed as f64])
    }

    /// The compensated velocity v' of each raw point, for a planar ego velocity
    /// (lateral, forward).
    pub fn compensated_planar(self, raw: &[[f32; 4]], velocity: [f64; 2]) -> Vec<f32> {
        let x = self.to_xy_plane(&points_to_tensor(raw).unsqueeze(0));
        let v = Tensor::from_slice(&velocity.map(|c| c as f32));
        Vec::<f32>::try_from(compensate_planar(&x, &v).select(-1, 3).flatten(0, -1)).expect("float32 velocities")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn evidence_scales_each_point_by_the_uncertainty_the_ego_motion_leaves_on_it() {
        // Ahead (sees the forward σ), to the right (the lateral σ), and at 45° (both); v'
        // 0.3, 0.1 and 2.0 m/s; σ (lateral 0.2, forward 0.4), band 0.15.
        let x = Tensor::from_slice(&[0.0f32, 10.0, 0.0, 0.3, 5.0, 0.0, 1.0, 0.1, 3.0, 3.0, 0.0, 2.0]).view([1, 3, 4]);
        let sigma = Tensor::from_slice(&[0.2f32, 0.4]);
        let e = Evidence { band: 0.15, margin: None, support: None }.of(&x, &sigma, &x);
        let got = Vec::<f32>::try_from(e.flatten(0, -1)).unwrap();
        let diagonal = (0.5f32 * 0.2 * 0.2 + 0.5 * 0.4 * 0.4 + 0.15 * 0.15).sqrt();
        let want = [
            0.3 / (0.4f32 * 0.4 + 0.15 * 0.15).sqrt(),
            0.0,
            0.1 / (0.2f32 * 0.2 + 0.15 * 0.15).sqrt(),
            1.0,
            2.0 / diagonal,
            0.0,
        ];
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() < 1e-5, "{got:?} vs {want:?}");
        }
        // With the threshold's margin: (|v'| − 0.6) in the same units, its sign the call.
        let e = Evidence { band: 0.15, margin: Some(0.6), support: None }.of(&x, &sigma, &x);
        let margin = Vec::<f32>::try_from(e.select(-1, 2).flatten(0, -1)).unwrap();
        assert!((margin[0] - (0.3 - 0.6) / (0.4f32 * 0.4 + 0.15 * 0.15).sqrt()).abs() < 1e-5, "{margin:?}");
        assert!((margin[2] - (2.0 - 0.6) / diagonal).abs() < 1e-5, "{margin:?}");
        assert!(margin[0] < 0.0 && margin[1] < 0.0 && margin[2] > 0.0);
        // Far out of the static set: clipped.
        let fast = Tensor::from_slice(&[0.0f32, 10.0, 0.0, -30.0]).view([1, 1, 4]);
        let e = Evidence { band: 0.15, margin: Some(0.6), support: None }.of(
            &fast,
            &Tensor::from_slice(&[0.0f32, 0.0]),
            &fast,
        );
        let c = EVIDENCE_CLIP as f32;
        assert_eq!(Vec::<f32>::try_from(e.flatten(0, -1)).unwrap(), vec![-c, 0.0, c]);
    }

    #[test]
    fn a_point_is_supported_by_another_point_near_it_in_space_and_doppler() {
        let points = [
            [10.0f32, 20.0, 0.0, 3.0],
            [11.0, 21.0, 0.5, 3.4],   // 1.5 m and 0.4 m/s from the first: they support each other
            [-20.0, 30.0, 0.0, -2.0], // alone
            [0.0, 40.0, 0.0, 5.0],
            [0.5, 40.0, 0.0, 7.0], // near the one before, but 2 m/s apart: neither supported
            [-5.0, 10.0, 0.0, 1.0],
            [-5.0, 10.0, 0.0, 1.0], // a copy of the one before (a repeated sample): no support
            [14.0, 20.0, 0.0, 3.0], // 4 m from the first: past the radius
        ];
        let x = points_to_tensor(&points).unsqueeze(0);
        let support = Support { radius: 3.0, doppler: 1.0 };
        let got = Vec::<bool>::try_from(support.of(&x, &x).flatten(0, -1)).unwrap();
        assert_eq!(got, [true, true, false, false, false, false, false, false]);
        // Seen as a sample of a larger frame, NaN-padded: a point's support is in the frame.
        let frame = points_to_tensor(&[
            [10.0f32, 20.0, 0.0, 3.0],
            [-21.0, 31.0, 0.0, -2.5], // supports the lone point, which the sample left out
            [f32::NAN; 4],
        ])
        .unsqueeze(0);
        let sample = x.narrow(1, 0, 3);
        let from_frame = Vec::<bool>::try_from(support.of(&sample, &frame).flatten(0, -1)).unwrap();
        assert_eq!(from_frame, [false, true, true], "support from the frame, not the sample");
        // The evidence's last channel; the margin of the lone fast point turns negative,
        // that of the supported ones keeps its value and sign.
        let e = Evidence { band: 0.15, margin: Some(0.6), support: Some(support) };
        let out = e.of(&x, &Tensor::from_slice(&[0.0f32, 0.0]), &x);
        assert_eq!(out.size(), [1, 8, e.channels()]);
        assert_eq!(e.channels(), 4);
        let margin = Vec::<f32>::try_from(out.select(-1, 2).flatten(0, -1)).unwrap();
        let plain = Vec::<f32>::try_from(
            Evidence { support: None, ..e }
                .of(&x, &Tensor::from_slice(&[0.0f32, 0.0]), &x)
                .select(-1, 2)
                .flatten(0, -1),
        )
        .unwrap();
        assert!(plain[2] > 0.0 && margin[2] == -plain[2], "{margin:?} vs {plain:?}");
        assert!(margin[0] > 0.0 && margin[0] == plain[0] && margin[1] == plain[1]);
        let flag = Vec::<f32>::try_from(out.select(-1, 3).flatten(0, -1)).unwrap();
        assert_eq!(flag, got.iter().map(|&s| s as u8 as f32).collect::<Vec<_>>());
        // The margin alone, its support searched for the points past τ only: the same.
        let alone = e.margin_of(&x, &Tensor::from_slice(&[0.0f32, 0.0]), &x).unwrap();
        assert!(alone.equal(&out.select(-1, 2)), "{alone} vs {}", out.select(-1, 2));
        assert!(Evidence { margin: None, ..e }.margin_of(&x, &Tensor::from_slice(&[0.0f32, 0.0]), &x).is_none());
        // With points below τ, supported or not, beside the fast ones.
        let slow = [[0.0f32, 10.0, 0.0, 0.1], [0.5, 10.0, 0.0, 0.2], [20.0, 20.0, 0.0, 3.0], [-9.0, 9.0, 0.0, 0.3]];
        let y = points_to_tensor(&[&points[..], &slow[..]].concat()).unsqueeze(0);
        let sigma = Tensor::from_slice(&[0.1f32, 0.2]);
        let alone = e.margin_of(&y, &sigma, &y).unwrap();
        let channel = e.of(&y, &sigma, &y).select(-1, 2);
        assert!(alone.equal(&channel), "{alone} vs {channel}");
        assert!(Vec::<f32>::try_from(alone.flatten(0, -1)).unwrap()[8..].iter().filter(|&&m| m < 0.0).count() == 4);
    }

    #[test]
    fn a_radial_doppler_is_moved_into_the_xy_plane_and_a_horizontal_one_is_taken_as_it_is() {
        // 30° above the horizon, 10 m/s along the line of sight: 10 / cos 30° in the plane.
        let x = Tensor::from_slice(&[0.0f32, 3f32.sqrt(), 1.0, -10.0]).view([1, 1, 4]);
        let radial = Vec::<f32>::try_from(Doppler::Radial.to_xy_plane(&x).flatten(0, -1)).unwrap();
        assert!((radial[3] + 10.0 / (3f32.sqrt() / 2.0)).abs() < 1e-4, "{radial:?}");
        assert!(Doppler::Horizontal.to_xy_plane(&x).equal(&x));
        // A static point ahead of a sensor at 5 m/s whose v is horizontal: v' = 0 when read so.
        let raw = [[0.0f32, 3f32.sqrt(), 1.0, -5.0]];
        assert_eq!(Doppler::Horizontal.compensated(&raw, 5.0), [0.0]);
        assert!(Doppler::Radial.compensated(&raw, 5.0)[0] < -0.5);
    }

    #[test]
    fn planar_compensation_zeroes_static_points_of_a_sideways_motion() {
        // A sensor moving at (lateral 0.7, forward 10) m/s: a static point at direction u
        // has v = −(0.7 u_x + 10 u_y).
        let dirs = [[3.0f32, 4.0], [-4.0, 3.0], [1.0, 0.0], [0.0, -2.0]];
        let points: Vec<[f32; 4]> = dirs
            .iter()
            .map(|[x, y]| {
                let r = (x * x + y * y).sqrt();
                [*x, *y, 0.5, -(0.7 * x + 10.0 * y) / r]
            })
            .collect();
        let x = points_to_tensor(&points).unsqueeze(0);
        let planar = compensate_planar(&x, &Tensor::from_slice(&[0.7f32, 10.0]));
        let v = Vec::<f32>::try_from(planar.select(-1, 3).flatten(0, -1)).unwrap();
        assert!(v.iter().all(|v| v.abs() < 1e-5), "{v:?}");
        // Forward-only compensation leaves each point the lateral part, −0.7 u_x.
        let forward = compensate(&x, &Tensor::from_slice(&[10.0f32]));
        let left = Vec::<f32>::try_from(forward.select(-1, 3).flatten(0, -1)).unwrap();
        assert!((left[0] + 0.7 * 0.6).abs() < 1e-5 && (left[1] - 0.7 * 0.8).abs() < 1e-5, "{left:?}");
        let no_lateral = compensate_planar(&x, &Tensor::from_slice(&[0.0f32, 10.0]));
        assert!(no_lateral.equal(&forward), "no lateral speed: the forward compensation exactly");
    }
}
