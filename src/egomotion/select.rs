//! The learned model chooses, geometry measures. A frame's candidates are its consistent
//! sets of Doppler measurements (sequential full-frame RANSAC: the best-supported set,
//! refitted by least squares, then the best of the points left, and so on), and the
//! network's own estimate as one more. A conditional logit over each candidate's geometric
//! features picks one; the estimate is the chosen candidate's own fit. Where one of the
//! sets is the static world, its refit is as exact as RANSAC's; where none is (a convoy
//! outnumbers the world, or sea clutter spreads every set), the network's estimate can
//! win. σ is the chosen fit's, widened by how much the scorer hesitated: where two
//! candidates score close, σ covers both.
//!
//! Everything is libtorch ops on one frame, without a shape read back into Rust: the same
//! code runs in evaluation, in the velocity pass, in the stream, and traced into the
//! exported `stream.pt`, which feeds it frames of any size. The RANSAC hypotheses are a
//! fixed table of point-pair fractions, so that a frame's sets are a function of the
//! frame alone.

use crate::rng::Rng;
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

/// How the consistent sets are found: a set's inlier band (m/s), the most sets a frame
/// gives, and the fewest points a set may hold.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sets {
    pub band: f64,
    pub max_sets: usize,
    pub min_points: usize,
}

/// Two-point hypotheses drawn for each set. A set holding a share ε of the points left is
/// missed with probability (1 − ε²)^256: 3·10⁻⁵ at ε = 0.2, 8·10⁻² at ε = 0.1, where a
/// set is near the fewest points it may hold anyway.
pub const HYPOTHESES: i64 = 256;
/// The seed of the hypotheses' table: fixed, so that the export repeats evaluation.
const HYPOTHESIS_SEED: u64 = 0x5e1e_c7ed;

/// What the scorer sees of a candidate, each scaled to about unit size: its share of the
/// frame's points, its size against the largest set's, whether it is the largest, the
/// spread and span of its azimuths (rad), how compact it is (mean distance to its centroid
/// / 50 m), its mean range (/ 50 m), its height spread (/ 5 m), its forward and lateral
/// speed (/ 10 m/s), its mean residual (/ the inlier band), the share of the whole frame
/// its velocity explains, its forward speed's distance to the network's estimate
/// (log(1 + |Δ| / 0.3 m/s)), and whether it is the network's estimate.
pub const FEATURES: usize = 14;

/// The scale (m/s) of the distance to the network's estimate: an error a robot notices.
/// In m/s, not in the network's σ: that σ is fitted on the training frames, where the
/// network is right more often than on frames it has never seen.
pub const DISTANCE_SCALE: f64 = 0.3;

/// A frame's candidates, K = `max_sets` + 1 rows: the consistent sets in the order found
/// (rows past the last set found are not valid), then the network's estimate.
#[derive(Debug)]
pub struct Candidates {
    /// `K×2` (lateral, forward) m/s.
    pub velocity: Tensor,
    /// `K×2` their σ (lateral, forward): the least-squares refit's, or the network's.
    pub sigma: Tensor,
    /// `K×FEATURES`.
    pub features: Tensor,
    /// `K` booleans.
    pub valid: Tensor,
    /// The points of the frame's largest valid set (a float scalar): fewer than
    /// `SPARSE_POINTS` make the frame sparse, whose σ has a scale of its own.
    pub largest: Tensor,
}

/// A frame whose largest consistent set has fewer points than this is sparse: the count
/// by which the data's frame categories call a frame sparse (`sparse_static_points`). Its
/// fit's σ, from few points, errs otherwise than a full frame's, and its scale is its own.
pub const SPARSE_POINTS: f64 = 30.0;

/// A frame as the fits see it: each point's unit XY direction, radial velocity, and
/// whether it is off the sensor's vertical axis (a direction exists).
struct Geometry {
    xyz: Tensor,
    u: Tensor,
    d: Tensor,
    usable: Tensor,
}

impl Geometry {
    /// `points` `M×4`, v in the XY plane.
    fn of(points: &Tensor) -> Geometry {
        let points = points.to_kind(Kind::Float);
        let xy = points.narrow(-1, 0, 2);
        let norm = xy.norm_scalaropt_dim(2, [-1], true);
        Geometry {
            xyz: points.narrow(-1, 0, 3),
            u: &xy / norm.clamp_min(1e-6),
            d: points.select(-1, 3),
            usable: norm.squeeze_dim(-1).gt(1e-6).to_kind(Kind::Float),
        }
    }

    /// The Doppler residuals `K×M` of velocities `K×2`.
    fn residuals(&self, v: &Tensor) -> Tensor {
        self.d.unsqueeze(0) + v.matmul(&self.u.tr())
    }

    /// The least squares of the points weighted by `w` (`M`, 0 or 1): the velocity `2`
    /// and its σ `2` from the residual variance through the normal equations.
    fn least_squares(&self, w: &Tensor) -> (Tensor, Tensor) {
        let wu = &self.u * w.unsqueeze(-1);
        let a = wu.tr().matmul(&self.u);
        let b = -wu.tr().matmul(&self.d.unsqueeze(-1)).squeeze_dim(-1);
        let (axx, axy, ayy) = (a.get(0).get(0), a.get(0).get(1), a.get(1).get(1));
        let (bx, by) = (b.get(0), b.get(1));
        let det = (&axx * &ayy - axy.square()).clamp_min(1e-9);
        let v = Tensor::stack(&[(&ayy * &bx - &axy * &by) / &det, (&axx * &by - &axy * &bx) / &det], 0);
        let r = self.residuals(&v.unsqueeze(0)).squeeze_dim(0);
        let variance = (r.square() * w).sum(Kind::Float) / (w.sum(Kind::Float) - 2.0).clamp_min(1.0);
        let sigma = Tensor::stack(&[(&variance * &ayy / &det).sqrt(), (&variance * &axx / &det).sqrt()], 0);
        (v, sigma)
    }
}

/// The fixed table of hypotheses: `HYPOTHESES×2` fractions in [0, 1), each picking a
/// point among those left.
pub fn hypotheses(device: Device) -> Tensor {
    let mut rng = Rng::new(HYPOTHESIS_SEED);
    let r: Vec<f32> = (0..2 * HYPOTHESES).map(|_| rng.f64() as f32).collect();
    Tensor::from_slice(&r).view([HYPOTHESES, 2]).to_device(device)
}

/// One consistent set: its refit, σ, points (`M`, 0 or 1) and whether it was found.
struct Set {
    velocity: Tensor,
    sigma: Tensor,
    members: Tensor,
    valid: Tensor,
}

/// The best-supported set among the points `remaining` (`M`, 0 or 1), as RANSAC finds it:
/// every hypothesis's inliers within the band, the refit of the largest, its inliers.
fn best_set(g: &Geometry, remaining: &Tensor, r: &Tensor, sets: &Sets) -> Set {
    let left = remaining.sum(Kind::Float);
    // The points left first, in their order: a fraction f of the table picks the
    // floor(f · left)-th of them.
    let order = (remaining * -1.0 + 1.0).argsort_stable(true, 0, false);
    let pick = (r * &left).floor().minimum(&(&left - 1.0).clamp_min(0.0)).to_kind(Kind::Int64);
    let at = |k: i64| order.index_select(0, &pick.select(1, k));
    let (i, j) = (at(0), at(1));
    let (ui, uj) = (g.u.index_select(0, &i), g.u.index_select(0, &j));
    let (di, dj) = (g.d.index_select(0, &i), g.d.index_select(0, &j));
    let (ui0, ui1, uj0, uj1) = (ui.select(1, 0), ui.select(1, 1), uj.select(1, 0), uj.select(1, 1));
    let det = &ui0 * &uj1 - &ui1 * &uj0;
    let ok = det.abs().gt(1e-6);
    let safe = det.where_scalarother(&ok, 1.0);
    let v =
        Tensor::stack(&[(-&di * &uj1 + &dj * &ui1) / &safe, (-&ui0 * &dj + &uj0 * &di) / &safe], 1) * ok.unsqueeze(-1);
    let inliers = g.residuals(&v).abs().lt(sets.band).to_kind(Kind::Float) * remaining.unsqueeze(0);
    let count = inliers.sum_dim_intlist(1, false, Kind::Float).where_scalarother(&ok, -1.0);
    let best = count.argmax(0, true);
    let (velocity, sigma) = g.least_squares(&inliers.index_select(0, &best).squeeze_dim(0));
    let members =
        g.residuals(&velocity.unsqueeze(0)).squeeze_dim(0).abs().lt(sets.band).to_kind(Kind::Float) * remaining;
    let min = sets.min_points as f64;
    let valid = left.ge(min).logical_and(&members.sum(Kind::Float).ge(min)).logical_and(&count.max().gt(0.0));
    Set { velocity, sigma, members, valid }
}

/// The consistent sets of a frame, largest first as RANSAC finds them: `max_sets` rows,
/// those after the first that holds fewer than `min_points` not valid (and zero).
fn consistent_sets(g: &Geometry, sets: &Sets, r: &Tensor) -> Set {
    let mut remaining = g.usable.shallow_clone();
    let mut still = g.usable.ones_like().sum(Kind::Float).gt(0.0);
    let mut found = Vec::new();
    for _ in 0..sets.max_sets {
        let s = best_set(g, &remaining, r, sets);
        still = still.logical_and(&s.valid);
        let keep = still.to_kind(Kind::Float);
        remaining = &remaining * (&s.members * &keep * -1.0 + 1.0);
        found.push(Set {
            velocity: s.velocity * &keep,
            sigma: s.sigma.nan_to_num(0.0, None, None) * &keep,
            members: s.members * &keep,
            valid: still.shallow_clone(),
        });
    }
    let cat = |f: fn(&Set) -> &Tensor| Tensor::stack(&found.iter().map(f).collect::<Vec<_>>(), 0);
    Set {
        velocity: cat(|s| &s.velocity),
        sigma: cat(|s| &s.sigma),
        members: cat(|s| &s.members),
        valid: cat(|s| &s.valid),
    }
}

/// The candidates of a frame (`points` `M×4`, v in the XY plane): its consistent sets
/// (found with the table `hypotheses`), then the network's estimate (`network` `2`,
/// lateral and forward m/s, with its σ `2`).
pub fn candidates(
    points: &Tensor,
    network: &Tensor,
    network_sigma: &Tensor,
    sets: &Sets,
    hypotheses: &Tensor,
) -> Candidates {
    let g = Geometry::of(points);
    let found = consistent_sets(&g, sets, hypotheses);
    let network = network.to_kind(Kind::Float).view([1, 2]);
    let explained = g.residuals(&network).abs().lt(sets.band).to_kind(Kind::Float) * &g.usable;
    let velocity = Tensor::cat(&[&found.velocity, &network], 0);
    let members = Tensor::cat(&[&found.members, &explained], 0);
    let set_valid = found.valid.to_kind(Kind::Float);
    let network_row = set_valid.narrow(0, 0, 1).ones_like();
    let is_set = Tensor::cat(&[&set_valid, &network_row.zeros_like()], 0);
    let is_network = Tensor::cat(&[set_valid.zeros_like(), network_row.shallow_clone()], 0);
    let features = features(&g, &velocity, &members, &is_set, &is_network, &network, sets.band);
    let largest = (found.members.sum_dim_intlist(1, false, Kind::Float) * &set_valid).max();
    Candidates {
        velocity,
        sigma: Tensor::cat(&[&found.sigma, &network_sigma.to_kind(Kind::Float).view([1, 2])], 0),
        features,
        valid: Tensor::cat(&[&set_valid, &network_row], 0).gt(0.0),
        largest,
    }
}

/// The `K×FEATURES` features of candidates `velocity` `K×2` with their points `members`
/// `K×M`: the sets found (`is_set`) and the network's estimate (`is_network`).
fn features(
    g: &Geometry,
    velocity: &Tensor,
    members: &Tensor,
    is_set: &Tensor,
    is_network: &Tensor,
    network: &Tensor,
    band: f64,
) -> Tensor {
    let n = g.usable.sum(Kind::Float).clamp_min(1.0);
    let count = members.sum_dim_intlist(1, false, Kind::Float);
    let per = count.clamp_min(1.0);
    let mean = |x: &Tensor| (x * members).sum_dim_intlist(-1, false, Kind::Float) / &per;
    let spread = |x: &Tensor| {
        let m = mean(x).unsqueeze(-1);
        mean(&(x - m).square()).sqrt()
    };
    let (x, y, z) =
        (g.xyz.select(-1, 0).unsqueeze(0), g.xyz.select(-1, 1).unsqueeze(0), g.xyz.select(-1, 2).unsqueeze(0));
    let azimuth = x.atan2(&y);
    let largest = (&count * is_set).max();
    let is_largest = count.eq_tensor(&largest).to_kind(Kind::Float) * is_set;
    let inside = members.gt(0.0);
    let top = azimuth.where_scalarother(&inside, f64::NEG_INFINITY).amax(-1, false);
    let bottom = azimuth.where_scalarother(&inside, f64::INFINITY).amin(-1, false);
    let span = (top - bottom).where_scalarother(&count.gt(0.0), 0.0);
    let (cx, cy) = (mean(&x).unsqueeze(-1), mean(&y).unsqueeze(-1));
    let compact = ((&x - cx).square() + (&y - cy).square()).sqrt();
    let residual = g.residuals(velocity).abs();
    let support = (residual.lt(band).to_kind(Kind::Float) * &g.usable).sum_dim_intlist(-1, false, Kind::Float) / &n;
    let forward = velocity.select(1, 1);
    let distance = ((&forward - network.get(0).get(1)).abs() / DISTANCE_SCALE).log1p();
    let columns = [
        &count / &n,
        &count / largest.clamp_min(1.0),
        is_largest,
        spread(&azimuth),
        span,
        mean(&compact) / 50.0,
        mean(&x.hypot(&y)) / 50.0,
        spread(&z) / 5.0,
        &forward / 10.0,
        velocity.select(1, 0) / 10.0,
        mean(&residual) / band,
        support,
        distance,
        is_network.shallow_clone(),
    ];
    Tensor::stack(&columns, 1) * is_set.maximum(is_network).unsqueeze(-1)
}

/// A conditional logit over candidates: score w · (f − mean) / scale, the choice a softmax
/// over a frame's valid candidates. Trained on frames whose right candidate is known; as
/// a JSON file it is a few dozen numbers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scorer {
    pub mean: Vec<f64>,
    pub scale: Vec<f64>,
    pub weights: Vec<f64>,
    /// σ's calibration factors by what was chosen (`Chosen`), each chosen on the
    /// validation split's frames of its kind (1 leaves σ as computed).
    pub sigma_scale: [f64; CHOSEN],
    /// The same for sparse frames (`SPARSE_POINTS`), chosen on the validation split's
    /// sparse frames of each kind; none for a selector written before it, whose sparse
    /// frames take `sigma_scale`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sparse_scale: Option<[f64; CHOSEN]>,
    /// The temperature of the probabilities σ's hesitation weighs the candidates by (the
    /// choice, their argmax, is the same at any): the logit's probabilities are fitted to
    /// pick the right candidate, not to say how likely the others are, and a few per cent
    /// on a candidate metres away widens σ more than the errors do. Chosen on the
    /// validation split with the scales; 1 for a selector written before it.
    #[serde(default = "one")]
    pub temperature: f64,
    /// σ₂ / σ: where one Gaussian cannot hold both 68 % within 1σ and 95 % within 2σ
    /// (the errors are heavy-tailed), σ is scaled for 1σ (`sigma_scale`) and σ₂ = tail · σ
    /// is the σ for 2σ and 3σ, chosen on the validation split. 1 for a selector written
    /// before it, whose one σ was a compromise of both.
    #[serde(default = "one")]
    pub tail: f64,
    /// m/s, added in quadrature to a consistent set's least-squares σ (both components):
    /// the part of a refit's error that does not shrink with that σ (the Doppler's
    /// quantisation, the angles' noise, which the least squares takes as exact, the set's
    /// own bias). Without it one scale fits σ to the validation frames, and a block of
    /// frames whose σ is larger (faster, fewer points) is covered far more than 68 %
    /// where their errors are not larger. A property of the geometry, not of the scorer:
    /// fitted on the largest sets of the train and validation frames (`Calibration::floor`).
    /// 0 for a selector written before it.
    #[serde(default)]
    pub floor: f64,
    /// The frames the scorer knows; none for a selector written before it had one, which
    /// then calls every frame known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub domain: Option<Domain>,
}

/// The training domain of a scorer, in two parts, each with a limit chosen on the
/// validation split (`Scorer::set_limits`):
/// - every standardised feature's range over the train split's valid candidates, the
///   consistent sets' and the network's estimate's each their own, and how far past it
///   (in standard deviations of the feature) a frame's candidates may reach. The
///   network's estimate is another kind of candidate than a set: in training it lands on
///   the world's set, so it explains a large share of the points, where the sets range
///   from the world to a handful of points. A network estimate that explains fewer points
///   than in any training frame (a water scene at a standstill, read with a network
///   trained on road) is out of the domain, though the sets' range would hold it;
/// - the network's disagreement with the geometry: the distance feature of the
///   consistent set nearest the network's estimate (log(1 + |Δ| / 0.3 m/s)). In the
///   training domain the network lands on one of the frame's sets, the world's, even
///   where a convoy is larger; out of it, the learned estimate leaves the geometry.
///
/// A frame unlike the training frames is where the selection is confidently wrong: the
/// network's estimate, which is learned, is off, and the scorer's weights extrapolate
/// while its softmax stays as sure as in training. So out of the domain the choice is
/// not trusted (`Weights::choose`): the estimate falls back to the geometric choice, the
/// largest consistent set (full-frame RANSAC's answer), and σ widens to cover every
/// candidate, the network's included. Keeping the scorer's choice with a wide σ alone
/// would leave a robot that ignores σ with the learned error.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Domain {
    /// The consistent sets' range (for a selector written before `network`, every
    /// candidate's).
    pub low: Vec<f64>,
    pub high: Vec<f64>,
    /// The network estimate's own range; none for a selector written before it, whose
    /// network estimate takes the sets' range.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub network: Option<FeatureRange>,
    /// Standard deviations past the range.
    #[serde(with = "unlimited_as_null")]
    pub margin: f64,
    /// The largest disagreement still known.
    #[serde(with = "unlimited_as_null")]
    pub disagreement: f64,
    /// Whether the scorer may choose an unsupported set (`unsupported`): one that neither
    /// the geometry nor the network speaks for, only the scorer's other features, which
    /// out of the domain extrapolate. Trusted where the validation frames on which the
    /// scorer chose such a set came out better for it than the largest set would have; not
    /// where they came out level or worse, nor where validation shows none. Trusted for a
    /// selector written before it.
    #[serde(default = "trusted")]
    pub unsupported_trusted: bool,
}

/// Every standardised feature's lowest and highest value over the train split's
/// candidates of one kind.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FeatureRange {
    pub low: Vec<f64>,
    pub high: Vec<f64>,
}

fn one() -> f64 {
    1.0
}

fn trusted() -> bool {
    true
}

/// A limit as JSON writes it: null for none (JSON has no infinity).
mod unlimited_as_null {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        if v.is_finite() {
            s.serialize_f64(*v)
        } else {
            s.serialize_none()
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::INFINITY))
    }
}

/// The share of validation frames (known, as the training frames are) that the domain's
/// features' margin may call unknown: its false alarms.
pub const DOMAIN_FALSE_ALARMS: f64 = 0.01;

/// What a frame's choice was, by which σ is calibrated: its errors differ in kind. The
/// largest set is RANSAC's answer, right where the world is the largest set; another set
/// is a choice against RANSAC (a convoy passed over, or a mistake); the network's
/// estimate is the fallback where no set fits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Chosen {
    LargestSet = 0,
    OtherSet = 1,
    Network = 2,
}

pub const CHOSEN: usize = 3;

impl Chosen {
    pub const ALL: [Chosen; CHOSEN] = [Chosen::LargestSet, Chosen::OtherSet, Chosen::Network];

    pub fn name(self) -> &'static str {
        match self {
            Chosen::LargestSet => "the largest set",
            Chosen::OtherSet => "another set",
            Chosen::Network => "the network's estimate",
        }
    }
}

/// A frame's choice: the chosen candidate's velocity `2` (lateral, forward), σ `2` widened
/// by the scorer's hesitation and scaled (and, out of the domain, widened to every valid
/// candidate), the chosen row, its kind (`Chosen` as an int64 scalar), every candidate's
/// probability, and whether the frame is out of the domain or the scorer's choice one the
/// domain does not trust (a boolean scalar).
#[derive(Debug)]
pub struct Choice {
    pub velocity: Tensor,
    pub sigma: Tensor,
    pub chosen: Tensor,
    pub kind: Tensor,
    pub probabilities: Tensor,
    pub unknown: Tensor,
    /// Whether the frame is sparse (`SPARSE_POINTS`; a boolean scalar).
    pub sparse: Tensor,
}

/// Full-batch gradient steps of the training: the loss is convex, so enough steps at a
/// fixed rate reach its minimum whatever the start, and the result is deterministic.
const STEPS: usize = 400;
const RATE: f64 = 0.5;

impl Scorer {
    /// The weights that maximise the mean log probability of each frame's `target`
    /// candidate, less `l2` · |w|², over features standardised on these frames' valid
    /// candidates. Frames with one candidate teach nothing and are left out.
    pub fn fit(frames: &[(&Candidates, i64)], l2: f64) -> Scorer {
        let untrained = Scorer {
            mean: vec![0.0; FEATURES],
            scale: vec![1.0; FEATURES],
            weights: vec![0.0; FEATURES],
            sigma_scale: [1.0; CHOSEN],
            sparse_scale: None,
            temperature: 1.0,
            tail: 1.0,
            floor: 0.0,
            domain: None,
        };
        if frames.is_empty() {
            return untrained;
        }
        let stack = |f: fn(&Candidates) -> &Tensor| {
            Tensor::stack(&frames.iter().map(|(c, _)| f(c).to_device(Device::Cpu)).collect::<Vec<_>>(), 0)
        };
        let f = stack(|c| &c.features).to_kind(Kind::Double);
        let valid = stack(|c| &c.valid);
        let v = valid.to_kind(Kind::Double);
        let vv = v.unsqueeze(-1);
        let count = v.sum(Kind::Double).clamp_min(1.0);
        let mean = (&f * &vv).sum_dim_intlist(&[0i64, 1][..], false, Kind::Double) / &count;
        let variance = ((&f - &mean).square() * &vv).sum_dim_intlist(&[0i64, 1][..], false, Kind::Double) / &count;
        let scale = variance.sqrt().clamp_min(1e-6);
        let z = (&f - &mean) / &scale * &vv;
        let used = v.sum_dim_intlist(1, false, Kind::Double).gt(1.0).to_kind(Kind::Double);
        let n_used = used.sum(Kind::Double).double_value(&[]);
        let to_vec = |t: &Tensor| Vec::<f64>::try_from(t).expect("float64 values");
        if n_used == 0.0 {
            return Scorer { mean: to_vec(&mean), scale: to_vec(&scale), ..untrained };
        }
        let targets: Vec<i64> = frames.iter().map(|(_, t)| *t).collect();
        let k = valid.size()[1];
        let y = Tensor::from_slice(&targets).one_hot(k).to_kind(Kind::Double);
        let invalid = valid.logical_not();
        let mut w = Tensor::zeros([FEATURES as i64], (Kind::Double, Device::Cpu));
        for _ in 0..STEPS {
            let p = z.matmul(&w).masked_fill(&invalid, f64::NEG_INFINITY).softmax(-1, Kind::Double);
            let g = (((p - &y) * used.unsqueeze(-1)).unsqueeze(-1) * &z).sum_dim_intlist(
                &[0i64, 1][..],
                false,
                Kind::Double,
            ) / n_used
                + &w * (2.0 * l2);
            w -= g * RATE;
        }
        // The last row of every frame is the network's estimate, the rows before its sets.
        let z = z.masked_fill(&valid.logical_not().unsqueeze(-1), f64::NAN);
        let range = |rows: Tensor| {
            let known = rows.select(1, 0).isnan().logical_not();
            let rows = rows.index(&[Some(known)]);
            FeatureRange { low: to_vec(&rows.amin(0, false)), high: to_vec(&rows.amax(0, false)) }
        };
        let sets = range(z.narrow(1, 0, k - 1).flatten(0, 1));
        let domain = Domain {
            low: sets.low,
            high: sets.high,
            network: Some(range(z.select(1, k - 1))),
            margin: f64::INFINITY,
            disagreement: f64::INFINITY,
            unsupported_trusted: true,
        };
        Scorer {
            mean: to_vec(&mean),
            scale: to_vec(&scale),
            weights: to_vec(&w),
            sigma_scale: [1.0; CHOSEN],
            sparse_scale: None,
            temperature: 1.0,
            tail: 1.0,
            floor: 0.0,
            domain: Some(domain),
        }
    }

    /// Sets the domain's limits from these validation frames and their true forward
    /// speeds. The features' margin is the smallest that calls at most
    /// `DOMAIN_FALSE_ALARMS` of them unknown. The disagreement's limit is where falling
    /// back to the largest set most lowers their MAE (none where it never does): the
    /// frames are taken in order of disagreement, most first, and the limit falls after
    /// the run whose fallbacks gain the most. So the validation frames are never estimated
    /// worse for the guard, and it catches what the training domain shows of a network
    /// that left the geometry. Whether an unsupported set is trusted (`Domain`) is what
    /// the frames where the scorer chose one say. Returns how many of those there were and
    /// what the largest set would have added to their summed error (m/s; negative where it
    /// would have taken some away). Without a domain, or without frames, nothing.
    pub fn set_limits(&mut self, frames: &[(&Candidates, f64)]) -> (usize, f64) {
        let Some(domain) = self.domain.as_mut().filter(|_| !frames.is_empty()) else { return (0, 0.0) };
        (domain.margin, domain.disagreement, domain.unsupported_trusted) = (f64::INFINITY, f64::INFINITY, true);
        let weights = self.on(Device::Cpu);
        let n = frames.len();
        let mut novelty: Vec<f64> = frames.iter().map(|(c, _)| weights.novelty(c).double_value(&[])).collect();
        novelty.sort_by(f64::total_cmp);
        let allowed = ((DOMAIN_FALSE_ALARMS * n as f64).floor() as usize).min(n - 1);
        let margin = novelty[n - 1 - allowed];
        // Each frame's disagreement, what falling back changes of its error, and whether
        // the scorer chose an unsupported set.
        let mut gains: Vec<(f64, f64, bool)> = frames
            .iter()
            .map(|(c, truth)| {
                let error = |row: &Tensor| (c.velocity.get(row.int64_value(&[0])).double_value(&[1]) - truth).abs();
                let scored = weights.choose(c).chosen.view([1]);
                let (largest, exists) = largest_set(c);
                let change = if exists.int64_value(&[]) != 0 { error(&largest) - error(&scored) } else { 0.0 };
                (disagreement(c).double_value(&[]), change, unsupported(c, &scored).int64_value(&[]) != 0)
            })
            .collect();
        let unsupported: Vec<f64> = gains.iter().filter(|g| g.2).map(|g| g.1).collect();
        let said = (unsupported.len(), unsupported.iter().sum::<f64>());
        gains.sort_by(|a, b| b.0.total_cmp(&a.0));
        let (mut sum, mut best, mut flagged) = (0.0, 0.0, 0);
        for (k, (_, change, _)) in gains.iter().enumerate() {
            sum += change;
            if sum < best - 1e-9 {
                (best, flagged) = (sum, k + 1);
            }
        }
        let limit = match flagged {
            0 => f64::INFINITY,
            // Every frame: any disagreement (never negative) is past it.
            k if k == n => -1.0,
            k => gains[k].0,
        };
        let domain = self.domain.as_mut().expect("a domain");
        (domain.margin, domain.disagreement, domain.unsupported_trusted) = (margin, limit, said.0 > 0 && said.1 > 0.0);
        said
    }

    /// The scorer as tensors on `device`.
    pub fn on(&self, device: Device) -> Weights {
        let t = |v: &[f64]| Tensor::from_slice(v).to_kind(Kind::Float).to_device(device);
        let unbounded = |sign: f64| vec![sign * f64::INFINITY; self.mean.len()];
        let (low, high, margin, disagreement, unsupported_trusted) = self.domain.as_ref().map_or_else(
            || (unbounded(-1.0), unbounded(1.0), f64::INFINITY, f64::INFINITY, true),
            |d| (d.low.clone(), d.high.clone(), d.margin, d.disagreement, d.unsupported_trusted),
        );
        let network = self.domain.as_ref().and_then(|d| d.network.clone());
        let network = network.unwrap_or_else(|| FeatureRange { low: low.clone(), high: high.clone() });
        Weights {
            mean: t(&self.mean),
            scale: t(&self.scale),
            weights: t(&self.weights),
            sigma_scale: t(&self.sigma_scale),
            sparse_scale: t(&self.sparse_scale.unwrap_or(self.sigma_scale)),
            temperature: t(&[self.temperature]),
            floor: t(&[self.floor]),
            low: t(&low),
            high: t(&high),
            network_low: t(&network.low),
            network_high: t(&network.high),
            margin: t(&[margin]),
            disagreement: t(&[disagreement]),
            unsupported_trusted: t(&[if unsupported_trusted { 1.0 } else { 0.0 }]).gt(0.5),
        }
    }
}

/// A scorer's numbers as tensors, made once: a traced graph records a tensor made from
/// Rust values inside it as zeros, so the export makes them before it traces.
#[derive(Debug)]
pub struct Weights {
    mean: Tensor,
    scale: Tensor,
    weights: Tensor,
    sigma_scale: Tensor,
    sparse_scale: Tensor,
    temperature: Tensor,
    floor: Tensor,
    low: Tensor,
    high: Tensor,
    network_low: Tensor,
    network_high: Tensor,
    margin: Tensor,
    disagreement: Tensor,
    /// A boolean `1`.
    unsupported_trusted: Tensor,
}

/// Column 13 of the features: whether a candidate is the network's estimate; 12: its
/// forward speed's distance to the network's; 2: whether it is the largest set.
const IS_NETWORK: i64 = 13;
const DISTANCE: i64 = 12;
const IS_LARGEST: i64 = 2;

/// The valid consistent sets of a frame (`K`, 0 or 1): the valid rows but the network's.
fn sets_of(c: &Candidates) -> Tensor {
    c.valid.to_kind(Kind::Float) * (c.features.select(1, IS_NETWORK) * -1.0 + 1.0)
}

/// How far the network's estimate is from the geometry: the distance feature of the
/// consistent set nearest it (0 where the frame has no set).
fn disagreement(c: &Candidates) -> Tensor {
    let sets = sets_of(c);
    let nearest = c.features.select(1, DISTANCE).masked_fill(&sets.eq(0.0), f64::INFINITY).amin(0, false);
    nearest.where_scalarother(&sets.sum(Kind::Float).gt(0.0), 0.0)
}

/// Whether candidate `row` (`1`) of a frame is an unsupported set (a boolean scalar): a
/// consistent set that is not the largest and is more than `DISTANCE_SCALE` from the
/// network's estimate. Neither the geometry's count nor the network speaks for it; in the
/// training domain that is rare, a convoy's world that the network missed, and out of it
/// the scorer's other features extrapolate.
fn unsupported(c: &Candidates, row: &Tensor) -> Tensor {
    let f = c.features.index_select(0, row).squeeze_dim(0);
    let set = f.get(IS_NETWORK).lt(0.5).logical_and(&f.get(IS_LARGEST).lt(0.5));
    // The distance feature is log(1 + |Δ| / DISTANCE_SCALE): past ln 2 is past the scale.
    set.logical_and(&f.get(DISTANCE).gt(std::f64::consts::LN_2))
}

/// The row of a frame's largest consistent set (`1`) and whether it has one.
fn largest_set(c: &Candidates) -> (Tensor, Tensor) {
    let largest = c.features.select(1, IS_LARGEST) * sets_of(c);
    (largest.argmax(0, true), largest.sum(Kind::Float).gt(0.0))
}

impl Weights {
    /// How far a frame's candidates reach past the training domain: the largest distance
    /// of a valid candidate's standardised feature outside its kind's training range (the
    /// sets' or the network estimate's), 0 inside.
    pub fn novelty(&self, c: &Candidates) -> Tensor {
        let z = (&c.features - &self.mean) / &self.scale;
        let network = c.features.select(1, IS_NETWORK).gt(0.5).unsqueeze(-1);
        let (low, high) =
            (self.network_low.where_self(&network, &self.low), self.network_high.where_self(&network, &self.high));
        let past = (&z - high).clamp_min(0.0) + (low - &z).clamp_min(0.0);
        (past.amax(-1, false) * c.valid.to_kind(Kind::Float)).amax(0, false)
    }

    /// Whether a frame is out of the domain (a boolean scalar): past either limit.
    pub fn unknown(&self, c: &Candidates) -> Tensor {
        let past = |x: Tensor, limit: &Tensor| x.gt_tensor(&limit.squeeze());
        past(self.novelty(c), &self.margin).logical_or(&past(disagreement(c), &self.disagreement))
    }

    /// The most probable valid candidate, with σ² its own σ² (a set's with the floor²) plus
    /// the probability-weighted squared distance of every candidate's velocity from it,
    /// times `sigma_scale`; out of the domain (`Domain`), or where it is an unsupported set
    /// the domain does not trust, the largest set, with σ² widened by the squared distance
    /// of the farthest valid candidate.
    pub fn choose(&self, c: &Candidates) -> Choice {
        let z = (&c.features - &self.mean) / &self.scale;
        let p = (z.matmul(&self.weights) / &self.temperature)
            .masked_fill(&c.valid.logical_not(), f64::NEG_INFINITY)
            .softmax(-1, Kind::Float);
        let scored = p.argmax(0, true);
        let (largest_row, has_largest) = largest_set(c);
        let untrusted = unsupported(c, &scored).logical_and(&self.unsupported_trusted.squeeze().logical_not());
        let unknown = self.unknown(c).logical_or(&untrusted);
        let chosen = largest_row.where_self(&unknown.logical_and(&has_largest), &scored);
        let velocity = c.velocity.index_select(0, &chosen);
        let hesitation = (p.unsqueeze(-1) * (&c.velocity - &velocity).square()).sum_dim_intlist(0, false, Kind::Float);
        let f = c.features.index_select(0, &chosen).squeeze_dim(0);
        let (network, largest) = (f.get(IS_NETWORK), f.get(IS_LARGEST));
        // A set's refit has the floor; the network's σ is its own.
        let own =
            c.sigma.index_select(0, &chosen).squeeze_dim(0).square() + self.floor.square() * (&network * -1.0 + 1.0);
        let kind = (&network * 2.0 + (largest * -1.0 + 1.0) * (&network * -1.0 + 1.0)).round().to_kind(Kind::Int64);
        let sparse = c.largest.lt(SPARSE_POINTS);
        let scale = self
            .sparse_scale
            .index_select(0, &kind.view([1]))
            .where_self(&sparse, &self.sigma_scale.index_select(0, &kind.view([1])));
        // Out of the domain, σ reaches every valid candidate, as if the scorer had no say.
        let farthest = ((&c.velocity - &velocity).square() * c.valid.to_kind(Kind::Float).unsqueeze(-1)).amax(0, false);
        let widened = unknown.to_kind(Kind::Float) * farthest;
        let sigma = ((own + hesitation) * scale.square() + widened).sqrt();
        Choice {
            velocity: velocity.squeeze_dim(0),
            sigma,
            chosen: chosen.squeeze_dim(0),
            kind,
            probabilities: p,
            unknown,
            sparse,
        }
    }
}

/// The forward speed of a frame's largest consistent set and its σ; none where the frame
/// has no set.
pub fn largest_forward(c: &Candidates) -> Option<(f64, f64)> {
    let (row, exists) = largest_set(c);
    let row = row.int64_value(&[0]);
    (exists.int64_value(&[]) != 0).then(|| (c.velocity.double_value(&[row, 1]), c.sigma.double_value(&[row, 1])))
}

/// The valid candidate nearest the true forward speed: what training teaches the scorer
/// to pick.
pub fn nearest(c: &Candidates, truth: f64) -> i64 {
    (c.velocity.select(1, 1).to_kind(Kind::Double) - truth)
        .abs()
        .masked_fill(&c.valid.logical_not(), f64::INFINITY)
        .argmin(0, false)
        .int64_value(&[])
}

/// The selection as a run keeps it (`selector.json`): how the sets are found, the
/// scorer, and the σ the network's estimate is given where its head has none.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Selector {
    pub sets: Sets,
    pub scorer: Scorer,
    /// m/s; for the paper's head, its validation MAE · √(π/2).
    pub network_sigma: f64,
}

impl Selector {
    /// A selector that has not learned yet: its candidates are those it will choose among.
    pub fn untrained(sets: Sets, network_sigma: f64) -> Selector {
        Selector { sets, scorer: Scorer::fit(&[], 0.0), network_sigma }
    }

    /// The selector ready to run on `device`.
    pub fn on(&self, device: Device) -> Ready {
        Ready {
            sets: self.sets,
            network_sigma: self.network_sigma,
            hypotheses: hypotheses(device),
            weights: self.scorer.on(device),
            tail: self.scorer.tail,
        }
    }
}

/// A selector with its tensors made (see `Weights`).
#[derive(Debug)]
pub struct Ready {
    sets: Sets,
    network_sigma: f64,
    hypotheses: Tensor,
    weights: Weights,
    tail: f64,
}

impl Ready {
    /// σ₂ / σ (`Scorer::tail`).
    pub fn tail(&self) -> f64 {
        self.tail
    }

    /// The candidates of a frame (`points` `M×4`, v in the XY plane) given the network's
    /// velocity `2` (lateral, forward) and its σ `2`, or `network_sigma` for both.
    pub fn candidates(&self, points: &Tensor, network: &Tensor, sigma: Option<&Tensor>) -> Candidates {
        let sigma = sigma.map_or_else(|| network.ones_like() * self.network_sigma, Tensor::shallow_clone);
        candidates(points, network, &sigma, &self.sets, &self.hypotheses)
    }

    pub fn choose(&self, points: &Tensor, network: &Tensor, sigma: Option<&Tensor>) -> Choice {
        self.weights.choose(&self.candidates(points, network, sigma))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SETS: Sets = Sets { band: 0.15, max_sets: 4, min_points: 5 };

    /// `n` points over ±57° at `range` whose Doppler is what a sensor moving forward at
    /// `speed` sees of static points.
    fn points(n: usize, speed: f64, range: f64) -> Vec<[f32; 4]> {
        (0..n)
            .map(|i| {
                let a = -1.0 + 2.0 * i as f64 / n as f64;
                [(range * a.sin()) as f32, (range * a.cos()) as f32, 0.0, (-speed * a.cos()) as f32]
            })
            .collect()
    }

    fn tensor(p: &[[f32; 4]]) -> Tensor {
        Tensor::from_slice(&p.concat()).view([-1, 4])
    }

    fn of(network: [f32; 2], sigma: f32, p: &[[f32; 4]]) -> Candidates {
        let h = hypotheses(Device::Cpu);
        candidates(&tensor(p), &Tensor::from_slice(&network), &Tensor::from_slice(&[sigma, sigma]), &SETS, &h)
    }

    fn column(t: &Tensor) -> Vec<f32> {
        Vec::<f32>::try_from(t.to_kind(Kind::Float).flatten(0, -1)).unwrap()
    }

    #[test]
    fn two_consistent_sets_give_two_candidates_with_their_own_refits() {
        let mut frame = points(40, 9.0, 20.0);
        // A convoy driving 8.5 m/s beside and ahead of the sensor: consistent with 0.5 m/s.
        frame.extend(points(25, 0.5, 30.0));
        let c = of([0.0, 8.5], 0.4, &frame);
        let valid: Vec<bool> = Vec::<bool>::try_from(&c.valid).unwrap();
        assert_eq!(valid, [true, true, false, false, true], "two sets and the network's estimate");
        let forward = column(&c.velocity.select(1, 1));
        assert!((forward[0] - 9.0).abs() < 1e-4 && (forward[1] - 0.5).abs() < 1e-4, "{forward:?}");
        let f = |k: i64| column(&c.features.get(k));
        assert!((f(0)[0] - 40.0 / 65.0).abs() < 1e-6, "the world's share: {:?}", f(0));
        assert!((f(1)[0] - 25.0 / 65.0).abs() < 1e-6 && (f(1)[1] - 25.0 / 40.0).abs() < 1e-6, "{:?}", f(1));
        assert_eq!((f(0)[2], f(1)[2], f(4)[2]), (1.0, 0.0, 0.0), "only the world's set is the largest");
        assert_eq!((f(0)[13], f(4)[13]), (0.0, 1.0));
        assert_eq!(f(2), vec![0.0; FEATURES], "a set not found has no features");
        // The refit's σ is that of exact data: near zero.
        assert!(column(&c.sigma.get(0)).iter().all(|s| *s < 1e-3), "{:?}", column(&c.sigma));
    }

    #[test]
    fn too_few_points_leave_the_network_alone() {
        let c = of([0.2, 8.0], 0.5, &points(4, 9.0, 20.0));
        assert_eq!(Vec::<bool>::try_from(&c.valid).unwrap(), [false, false, false, false, true]);
        let scorer = Scorer::fit(&[(&c, 4)], 0.01);
        let s = scorer.on(Device::Cpu).choose(&c);
        assert_eq!((s.chosen.int64_value(&[]), s.kind.int64_value(&[])), (4, Chosen::Network as i64));
        assert_eq!(column(&s.velocity), [0.2, 8.0]);
        assert_eq!(column(&s.sigma), [0.5, 0.5], "the network's own σ, with nothing to hesitate over");
    }

    #[test]
    fn the_floor_widens_a_sets_sigma_and_leaves_the_networks() {
        let mut scorer = Scorer::fit(&[], 0.0);
        let world = of([0.0, 9.0], 0.5, &points(40, 9.0, 20.0));
        let alone = of([0.2, 8.0], 0.5, &points(4, 9.0, 20.0));
        let sigma = |scorer: &Scorer, c: &Candidates| {
            let s = scorer.on(Device::Cpu).choose(c);
            (s.kind.int64_value(&[]), column(&s.sigma))
        };
        let (kind, exact) = sigma(&scorer, &world);
        assert_eq!(kind, Chosen::LargestSet as i64);
        scorer.floor = 0.02;
        let (_, floored) = sigma(&scorer, &world);
        for (e, f) in exact.iter().zip(&floored) {
            assert!(((f * f - e * e).sqrt() - 0.02).abs() < 1e-5, "the set's σ {exact:?} with the floor: {floored:?}");
        }
        let (kind, network) = sigma(&scorer, &alone);
        assert_eq!(kind, Chosen::Network as i64);
        assert!(network.iter().all(|s| (s - 0.5).abs() < 1e-6), "the network's σ is its own: {network:?}");
    }

    /// Frames where a convoy outnumbers the world: the larger set is the convoy's, the
    /// world's is smaller but spread over the whole field of view and close to the
    /// network's estimate. Trained on such frames (and on frames where the world is the
    /// larger set), the scorer picks the world in a new convoy frame.
    #[test]
    fn the_scorer_learns_to_pass_over_a_larger_convoy() {
        let frame = |k: usize, convoy_first: bool| {
            let speed = 6.0 + k as f64 * 0.37;
            let (world, convoy) = if convoy_first { (20, 45) } else { (50, 15) };
            let mut f = points(world, speed, 25.0);
            // The convoy: a narrow group ahead, moving with the sensor.
            f.extend((0..convoy).map(|i| {
                let a = -0.1 + 0.2 * i as f64 / convoy as f64;
                [(15.0 * a.sin()) as f32, (15.0 * a.cos()) as f32, 0.5, (-0.2 * a.cos()) as f32]
            }));
            (of([0.0, speed as f32 + 0.3], 0.5, &f), speed)
        };
        let train: Vec<(Candidates, f64)> = (0..12).map(|k| frame(k, k % 2 == 0)).collect();
        let labelled: Vec<(&Candidates, i64)> = train.iter().map(|(c, truth)| (c, nearest(c, *truth))).collect();
        let scorer = Scorer::fit(&labelled, 0.01);
        let (c, truth) = frame(20, true);
        let first = column(&c.velocity.get(0));
        assert!(first[1].abs() < 1.0, "RANSAC's largest set is the convoy: {first:?}");
        let s = scorer.on(Device::Cpu).choose(&c);
        let chosen = column(&s.velocity);
        assert!(
            (chosen[1] as f64 - truth).abs() < 1e-3,
            "chose {chosen:?} with {:?}, truth {truth}",
            column(&s.probabilities)
        );
        assert!(s.chosen.int64_value(&[]) < 4, "the world's refit, not the network's estimate");
        assert_eq!(s.kind.int64_value(&[]), Chosen::OtherSet as i64, "a set that is not the largest");
    }

    #[test]
    fn sigma_covers_both_sets_where_the_scorer_hesitates() {
        let frame = [points(30, 9.0, 20.0), points(30, 4.0, 40.0)].concat();
        // The network sits halfway: neither set explains it, and its own σ is small.
        let c = of([0.0, 6.5], 0.1, &frame);
        let forward = column(&c.velocity.select(1, 1));
        let gap = (forward[0] - forward[1]).abs();
        assert!((gap - 5.0).abs() < 1e-3, "{forward:?}");
        // Equal weights: the three valid candidates score alike.
        let even = Scorer::fit(&[], 0.0);
        let s = even.on(Device::Cpu).choose(&c);
        // A third of the probability 5 m/s away and a third 2.5 m/s: σ ≥ sqrt(25/3 + 6.25/3) > 3 m/s.
        let sigma = column(&s.sigma)[1];
        assert!(sigma >= 3.0, "σ {sigma} must reach the other set, {gap} m/s away");
        let chosen = s.chosen.int64_value(&[]);
        assert!((column(&s.velocity)[1] - forward[chosen as usize]).abs() < 1e-6);
    }

    #[test]
    fn a_frame_unlike_the_training_frames_falls_back_to_the_largest_set_with_sigma_over_every_candidate() {
        // Training: a world at 20 m with a small convoy, at speeds 6–10 m/s, where the
        // network is right and the world's Doppler 0.5 m/s off: the scorer learns to trust
        // the network.
        let frame = |speed: f64, range: f64, convoy: f64, network: f64| {
            let mut f = points(50, speed, range);
            f.extend(points(12, convoy, range + 10.0));
            of([0.0, network as f32], 0.3, &f)
        };
        let at = |k: usize| 6.0 + 0.25 * k as f64;
        let train: Vec<(Candidates, f64)> = (0..16)
            .map(|k| (frame(at(k), 20.0 + k as f64 * 0.3, 0.5 + 0.1 * k as f64, at(k) + 0.5), at(k) + 0.5))
            .collect();
        let labelled: Vec<(&Candidates, i64)> = train.iter().map(|(c, t)| (c, nearest(c, *t))).collect();
        let mut scorer = Scorer::fit(&labelled, 0.01);
        // Validation: the same, but in two frames the network is 3 m/s off and the world's
        // set right: falling back there lowers the validation MAE, elsewhere it raises it.
        let val: Vec<(Candidates, f64)> = (0..8)
            .map(|k| {
                let speed = 6.1 + 0.5 * k as f64;
                let (network, truth) =
                    if k < 2 { (speed + 3.0, speed) } else { (speed + 0.5 + 0.01 * k as f64, speed + 0.5) };
                (frame(speed, 21.0 + k as f64 * 0.5, 0.8, network), truth)
            })
            .collect();
        scorer.set_limits(&val.iter().map(|(c, t)| (c, *t)).collect::<Vec<_>>());
        let domain = scorer.domain.clone().unwrap();
        assert!(domain.margin.is_finite() && domain.margin >= 0.0, "{domain:?}");
        let w = scorer.on(Device::Cpu);
        let off = |c: &Candidates| disagreement(c).double_value(&[]);
        assert!(domain.disagreement < off(&val[0].0).min(off(&val[1].0)), "{domain:?}");
        assert!(val[2..].iter().all(|(c, _)| w.unknown(c).int64_value(&[]) == 0), "the plain frames are known");
        assert_eq!(w.choose(&val[3].0).chosen.int64_value(&[]), 4, "where it is known, the network's estimate");
        // A network 4 m/s off the geometry: unknown, the world's set, σ over the network.
        let far = frame(8.0, 22.0, 0.7, 12.0);
        let c = w.choose(&far);
        assert_eq!(c.unknown.int64_value(&[]), 1, "{domain:?}, disagreement {}", off(&far));
        let chosen = column(&c.velocity)[1];
        assert!((chosen - 8.0).abs() < 1e-3, "the largest set: {chosen}");
        assert!(column(&c.sigma)[1] >= 4.0 - 1e-3, "σ {:?} must reach the network's 12 m/s", column(&c.sigma));
        // No limit is written as null, and read back as none.
        let unlimited =
            Scorer { domain: Some(Domain { disagreement: f64::INFINITY, ..domain.clone() }), ..scorer.clone() };
        let json = serde_json::to_string(&unlimited).unwrap();
        assert!(json.contains("\"disagreement\":null"), "{json}");
        let back = serde_json::from_str::<Scorer>(&json).unwrap().domain.unwrap();
        assert_eq!((back.disagreement, back.margin as f32), (f64::INFINITY, domain.margin as f32));
        // A selector written before the temperature and the domain: 1, and every frame known.
        let mut older = serde_json::to_value(&scorer).unwrap();
        older.as_object_mut().unwrap().retain(|k, _| k != "temperature" && k != "domain");
        let read: Scorer = serde_json::from_value(older).unwrap();
        assert_eq!((read.temperature, read.domain.is_none()), (1.0, true));
        let old = Scorer { domain: None, ..scorer };
        assert_eq!(old.on(Device::Cpu).choose(&far).unknown.int64_value(&[]), 0);
    }

    /// A scorer that prefers the smaller set (fewer points, and never the network's
    /// estimate) and knows every frame but for the unsupported sets.
    fn prefers_the_smaller_set() -> Scorer {
        let mut weights = vec![0.0; FEATURES];
        (weights[0], weights[IS_NETWORK as usize]) = (-1.0, -10.0);
        let domain = Domain {
            low: vec![-1e9; FEATURES],
            high: vec![1e9; FEATURES],
            network: None,
            margin: f64::INFINITY,
            disagreement: f64::INFINITY,
            unsupported_trusted: true,
        };
        Scorer { weights, domain: Some(domain), ..Scorer::fit(&[], 0.0) }
    }

    /// The network's estimate has a range of its own: one that explains fewer of the
    /// frame's points than in any training frame is out of the domain, though a set with
    /// as few would be in it; a selector written before keeps one range for both.
    #[test]
    fn the_networks_estimate_is_held_to_its_own_range() {
        let mut low = vec![-1e9; FEATURES];
        low[0] = 0.5;
        let domain = Domain {
            low: vec![-1e9; FEATURES],
            high: vec![1e9; FEATURES],
            network: Some(FeatureRange { low, high: vec![1e9; FEATURES] }),
            margin: 0.1,
            disagreement: f64::INFINITY,
            unsupported_trusted: true,
        };
        let scorer = Scorer { domain: Some(domain.clone()), ..Scorer::fit(&[], 0.0) };
        // The network says 5 m/s, which no point of the world at 9 m/s fits.
        let frame = of([0.0, 5.0], 0.3, &points(40, 9.0, 20.0));
        assert_eq!(column(&frame.features.get(4))[0], 0.0, "the network's estimate explains no point");
        let unknown = |s: &Scorer| s.on(Device::Cpu).choose(&frame).unknown.int64_value(&[]);
        assert_eq!(unknown(&scorer), 1);
        let older = Scorer { domain: Some(Domain { network: None, ..domain }), ..scorer.clone() };
        assert_eq!(unknown(&older), 0);
        // A frame whose network estimate is the world's is known.
        let agreed = of([0.0, 9.0], 0.3, &points(40, 9.0, 20.0));
        assert_eq!(scorer.on(Device::Cpu).choose(&agreed).unknown.int64_value(&[]), 0);
    }

    #[test]
    fn an_unsupported_set_is_chosen_only_where_validation_trusts_it() {
        // The world at 9 m/s is the largest set; a smaller one at 4 m/s; the network at
        // 6.5 m/s, 2.5 m/s from it: neither the count nor the network speaks for the 4.
        let frame = [points(40, 9.0, 20.0), points(20, 4.0, 40.0)].concat();
        let c = of([0.0, 6.5], 0.1, &frame);
        let speed = |s: &Scorer, c: &Candidates| column(&s.on(Device::Cpu).choose(c).velocity)[1];
        let scorer = prefers_the_smaller_set();
        assert!((speed(&scorer, &c) - 4.0).abs() < 1e-3, "trusted, the scorer's choice");
        assert_eq!(unsupported(&c, &scorer.on(Device::Cpu).choose(&c).chosen.view([1])).int64_value(&[]), 1);
        // Validation where the world was right: the largest set would have been better.
        let mut wrong = scorer.clone();
        let (n, gain) = wrong.set_limits(&[(&c, 9.0), (&c, 9.0)]);
        assert_eq!(n, 2);
        assert!((gain + 10.0).abs() < 1e-3, "the largest set takes 5 m/s off each: {gain}");
        assert!(!wrong.domain.as_ref().unwrap().unsupported_trusted);
        let choice = wrong.on(Device::Cpu).choose(&c);
        assert_eq!(choice.unknown.int64_value(&[]), 1, "an untrusted choice is not known");
        assert!((column(&choice.velocity)[1] - 9.0).abs() < 1e-3, "it falls back to the largest set");
        assert!(column(&choice.sigma)[1] >= 5.0 - 1e-3, "σ reaches the set passed over: {:?}", column(&choice.sigma));
        // Where the smaller set was right, it is trusted.
        let mut right = scorer.clone();
        assert_eq!(right.set_limits(&[(&c, 4.0)]).0, 1);
        assert!(right.domain.as_ref().unwrap().unsupported_trusted);
        assert!((speed(&right, &c) - 4.0).abs() < 1e-3);
        // Validation without such a choice (the network beside the smaller set) does not
        // trust one, and leaves the choice the network supports alone.
        let near = of([0.0, 4.1], 0.1, &frame);
        let mut unseen = scorer.clone();
        assert_eq!(unseen.set_limits(&[(&near, 4.0)]), (0, 0.0));
        assert!(!unseen.domain.as_ref().unwrap().unsupported_trusted);
        assert!((speed(&unseen, &near) - 4.0).abs() < 1e-3, "beside the network, the smaller set stays");
        assert!((speed(&unseen, &c) - 9.0).abs() < 1e-3, "away from it, the largest set");
        // A selector written before the field trusts it, as it did.
        let mut older = serde_json::to_value(&unseen).unwrap();
        older["domain"].as_object_mut().unwrap().remove("unsupported_trusted");
        let read: Scorer = serde_json::from_value(older).unwrap();
        assert!((speed(&read, &c) - 4.0).abs() < 1e-3);
    }
}
