//! What the methods of one evaluation share, each computed once and only where a method
//! asks for it: the split's pairs and samples, the learned EVE model and its predictions,
//! the validation split that methods choose their parameters on, and the MOS inputs.
//!
//! On other data than the run's (`evaluate --run RUN data_path=…`) that validation split
//! is the run's own (`Context::tuning`): a run used on new data brings the parameters it
//! chose where it was made, and the new data's labels score its test split, nothing else.

use super::fits;
use super::samples::{raw_samples, RawSample};
use crate::data::{Speeds, Split};
use crate::egomotion::EgoFit;
use crate::model::Model;
use crate::predict::{evaluate_eve, SpeedRow};
use crate::run::Session;
use crate::task::Task;
use anyhow::{bail, Result};
use std::cell::OnceCell;
use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;

/// `cell`'s value, computed by `init` the first time.
fn once<T>(cell: &OnceCell<T>, init: impl FnOnce() -> Result<T>) -> Result<&T> {
    if let Some(v) = cell.get() {
        return Ok(v);
    }
    let v = init()?;
    Ok(cell.get_or_init(|| v))
}

/// Frame pairs and their samples, drawn the first time they are asked for.
pub struct Samples {
    pub pairs: Vec<(u32, u32)>,
    drawn: OnceCell<Vec<RawSample>>,
}

impl Samples {
    fn new(pairs: Vec<(u32, u32)>) -> Samples {
        Samples { pairs, drawn: OnceCell::new() }
    }

    pub fn get(&self, s: &Session) -> &[RawSample] {
        self.drawn.get_or_init(|| raw_samples(s, self.pairs.clone()))
    }
}

/// A learned estimate as the consensus and the refit take it.
#[derive(Debug, Clone, Copy)]
pub struct Learned {
    pub speed: f32,
    pub sigma: f32,
    pub lateral: f32,
}

/// The learned estimates of `rows` by frame, with a σ for each: the head's own, or (for
/// the paper's head) `fallback_sigma`.
fn learned_by_frame(rows: &[SpeedRow], fallback_sigma: f32) -> HashMap<u32, Learned> {
    rows.iter()
        .map(|r| {
            let sigma = if r.sigma.is_nan() { fallback_sigma } else { r.sigma };
            (r.frames.0, Learned { speed: r.speed, sigma, lateral: r.lateral })
        })
        .collect()
}

/// A Gaussian error's σ from its mean absolute value: MAE · sqrt(π/2).
fn sigma_of_mae(mae: f64) -> f32 {
    (mae * std::f64::consts::FRAC_PI_2.sqrt()) as f32
}

/// The validation split as methods choose their parameters on it: its samples, the
/// learned model's predictions, and the σ the paper's head is given (its validation MAE
/// · √(π/2); NaN without validation pairs).
pub struct Validation {
    pub samples: Samples,
    /// The learned model's predictions.
    pub rows: Vec<SpeedRow>,
    pub learned: HashMap<u32, Learned>,
    pub fallback_sigma: f32,
    /// Whether the head gives its own σ.
    pub own_sigma: bool,
}

pub struct Context<'a> {
    pub s: &'a Session,
    pub split: Split,
    /// The split's EVE pairs and their samples.
    pub eve: Samples,
    eve_model: OnceCell<Model>,
    predicted: OnceCell<Vec<SpeedRow>>,
    /// The run's own data, where `s` holds other data.
    own: OnceCell<Session>,
    validation: OnceCell<Validation>,
    learned: OnceCell<HashMap<u32, Learned>>,
}

impl<'a> Context<'a> {
    pub fn new(s: &'a Session, split: Split) -> Result<Context<'a>> {
        let pairs = s.pairs(Task::Eve, split, None);
        if pairs.pairs.is_empty() {
            bail!("split {split} has no usable pairs (dropped {})", pairs.dropped_summary());
        }
        Ok(Context {
            s,
            split,
            eve: Samples::new(pairs.pairs),
            eve_model: OnceCell::new(),
            predicted: OnceCell::new(),
            own: OnceCell::new(),
            validation: OnceCell::new(),
            learned: OnceCell::new(),
        })
    }

    /// The run's best EVE model.
    pub fn eve_model(&self) -> Result<&Model> {
        once(&self.eve_model, || {
            let model = self.s.model(Task::Eve);
            self.s.load_best(Task::Eve, &model)?;
            Ok(model)
        })
    }

    /// The learned EVE model's predictions of the split's pairs.
    pub fn predicted(&self) -> Result<&[SpeedRow]> {
        once(&self.predicted, || Ok(evaluate_eve(self.s, self.eve_model()?, self.eve.pairs.clone())?.1))
            .map(Vec::as_slice)
    }

    /// The learned estimate of every evaluated frame, σ included (`Validation`).
    pub fn learned(&self) -> Result<&HashMap<u32, Learned>> {
        once(&self.learned, || Ok(learned_by_frame(self.predicted()?, self.validation()?.fallback_sigma)))
    }

    /// The session whose train and validation splits choose the methods' parameters: this
    /// one on the run's own data, the run's own data's on other data.
    pub fn tuning(&self) -> Result<&Session> {
        match self.s.other_data() {
            None => Ok(self.s),
            Some(_) => once(&self.own, || self.s.own_data()),
        }
    }

    /// Where the parameters were chosen, for the methods' notes: nothing on the run's own
    /// data, the run's data folder on other data.
    pub fn tuned_on(&self) -> String {
        match (self.s.other_data(), self.tuning()) {
            (Some(_), Ok(own)) => {
                format!(" (the run's own, of data_path {}, not the data evaluated)", own.cfg().data_path)
            }
            _ => String::new(),
        }
    }

    /// The validation split of `tuning`, its samples drawn from that session's data.
    pub fn validation(&self) -> Result<&Validation> {
        once(&self.validation, || {
            let tuning = self.tuning()?;
            let pairs = tuning.pairs(Task::Eve, Split::Val, None).pairs;
            if pairs.is_empty() {
                return Ok(Validation {
                    samples: Samples::new(Vec::new()),
                    rows: Vec::new(),
                    learned: HashMap::new(),
                    fallback_sigma: f32::NAN,
                    own_sigma: false,
                });
            }
            let (metrics, rows) = evaluate_eve(tuning, self.eve_model()?, pairs.clone())?;
            let fallback_sigma = sigma_of_mae(metrics.mae);
            Ok(Validation {
                samples: Samples::new(pairs),
                learned: learned_by_frame(&rows, fallback_sigma),
                own_sigma: !rows.iter().all(|r| r.sigma.is_nan()),
                rows,
                fallback_sigma,
            })
        })
    }

    /// The MOS inputs of the split: none where the run has no velocity predictions of this
    /// data or the split no MOS pairs, with the notes that say which.
    pub fn mos(&self, notes: &mut Vec<String>) -> Result<Option<MosData>> {
        let s = self.s;
        // A run of the EVE stage alone has no velocity predictions and no MOS rows; with
        // predictions and no MOS model, the threshold rows compare the speed sources. Other
        // data than the run's has its own predictions, which `compensate` makes.
        let exists = s.velocity_dir().exists();
        if let (Some(name), false) = (s.other_data(), exists) {
            notes.push(format!(
                "no MOS rows: no velocity predictions of {name}; run `radarmoseve compensate --run {} data_path={}` for them",
                s.run().root.display(),
                s.cfg().data_path
            ));
        }
        let has_speeds = s.cluster().agree(&[exists as i64])?[0] == 1;
        let speeds = if has_speeds { s.predicted_speeds()? } else { Default::default() };
        let pairs = s.pairs(Task::Mos, self.split, Some(&speeds)).pairs;
        if pairs.is_empty() {
            notes.push("no MOS rows: the run has no velocity predictions or the split no MOS pairs".into());
            return Ok(None);
        }
        let laterals = if has_speeds { s.predicted_laterals()? } else { Default::default() };
        let tuning = self.tuning()?;
        let val_speeds = match (s.other_data(), tuning.velocity_dir().exists()) {
            (None, _) => speeds.clone(),
            (Some(_), true) => tuning.predicted_speeds()?,
            (Some(_), false) => Default::default(),
        };
        let val = tuning.pairs(Task::Mos, Split::Val, Some(&val_speeds)).pairs;
        Ok(Some(MosData {
            samples: Samples::new(pairs),
            val: Samples::new(val),
            val_speeds,
            speeds,
            laterals,
            full_fits: OnceCell::new(),
        }))
    }
}

/// What the MOS rows share.
pub struct MosData {
    /// The split's MOS pairs and their samples.
    pub samples: Samples,
    /// The validation split's of `Context::tuning`, for the methods that choose a
    /// parameter, drawn from that session's data.
    pub val: Samples,
    /// The velocity pass's estimates of that data.
    pub val_speeds: Arc<Speeds>,
    /// The velocity pass's estimates (the network's, or the selection's in its place).
    pub speeds: Arc<Speeds>,
    /// Their lateral speeds, where the pass solved for them.
    pub laterals: BTreeMap<u32, f32>,
    full_fits: OnceCell<HashMap<u32, Option<EgoFit>>>,
}

impl MosData {
    /// The full-frame RANSAC fit of every MOS sample, for the rows that compensate with
    /// its speed and with its planar velocity.
    pub fn full_fits(&self, s: &Session) -> &HashMap<u32, Option<EgoFit>> {
        self.full_fits.get_or_init(|| {
            self.samples.get(s).iter().map(|x| (x.frame, fits::ransac_full(&s.cfg().baselines, x))).collect()
        })
    }
}
