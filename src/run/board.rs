//! TensorBoard event files under the run's `tb/`, laid out as PyTorch Lightning users
//! know them: per-epoch scalars (`eve/val_mae`), per-step training loss and learning rate
//! (`eve/step/train_loss`, `eve/step/lr`), the resolved config as hyperparameters (the
//! HParams dashboard) and as text, the test tables as scalars (`test/eve/<method>/mae`)
//! and the rendered pictures as images. Written through tensorboard-rs's event-file
//! writer with tensorboard-proto's messages, which carry every plugin's types.

use crate::config::Config;
use crate::run::{EpochRecord, RunDir};
use protobuf::well_known_types::Value;
use protobuf::{Message, RepeatedField};
use std::collections::HashMap;
use tensorboard_proto::api::{Experiment, HParamInfo, MetricInfo, MetricName, Status};
use tensorboard_proto::plugin_hparams::{HParamsPluginData, SessionEndInfo, SessionStartInfo};
use tensorboard_proto::summary::{Summary, SummaryMetadata, SummaryMetadata_PluginData, Summary_Image, Summary_Value};
use tensorboard_proto::tensor::TensorProto;
use tensorboard_proto::types::DataType;
use tensorboard_rs::summary_writer::FileWriter;

pub struct Board(FileWriter);

/// One summary value under `tag` for `plugin`, with `content` as the plugin's data.
fn plugin_value(tag: &str, plugin: &str, content: Vec<u8>) -> Summary_Value {
    let mut data = SummaryMetadata_PluginData::new();
    data.set_plugin_name(plugin.into());
    data.set_content(content);
    let mut meta = SummaryMetadata::new();
    meta.set_plugin_data(data);
    let mut v = Summary_Value::new();
    v.set_tag(tag.into());
    v.set_metadata(meta);
    v
}

fn summary(values: Vec<Summary_Value>) -> Summary {
    let mut s = Summary::new();
    s.set_value(RepeatedField::from_vec(values));
    s
}

/// A hyperparameter's value as the HParams plugin takes it: numbers and switches as such,
/// everything else as its YAML text.
fn hparam(v: &serde_yaml::Value) -> Value {
    let mut out = Value::new();
    match v {
        serde_yaml::Value::Bool(b) => out.set_bool_value(*b),
        serde_yaml::Value::Number(n) => out.set_number_value(n.as_f64().unwrap_or(f64::NAN)),
        serde_yaml::Value::String(s) => out.set_string_value(s.clone()),
        other => out.set_string_value(serde_yaml::to_string(other).unwrap_or_default().trim().to_string()),
    }
    out
}

impl Board {
    /// The run's board. Checked first: tensorboard-rs's writer panics, in its own thread,
    /// where the folder cannot be written.
    pub fn open(run: &RunDir) -> anyhow::Result<Board> {
        use anyhow::Context as _;
        let dir = run.tb();
        std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let probe = crate::fsutil::temp_path(&dir.join("probe"));
        std::fs::write(&probe, b"").with_context(|| format!("cannot write into {}", dir.display()))?;
        let _ = std::fs::remove_file(&probe);
        Ok(Board(FileWriter::new(dir)))
    }

    pub fn scalar(&mut self, tag: &str, value: f64, step: usize) {
        self.0.add_summary(tensorboard_rs::summary::scalar(tag, value as f32), step);
    }

    /// An epoch's scalars at step = the epoch counted from 1, as the console and
    /// metrics.jsonl count it; flushed so that a live TensorBoard follows.
    pub fn epoch(&mut self, r: &EpochRecord) {
        for (k, v) in &r.values {
            self.scalar(&format!("{}/{k}", r.stage), *v, r.epoch as usize + 1);
        }
        self.0.flush();
    }

    /// Markdown under `tag` in the Text dashboard.
    pub fn text(&mut self, tag: &str, markdown: &str, step: usize) {
        let mut t = TensorProto::new();
        t.set_dtype(DataType::DT_STRING);
        t.set_string_val(RepeatedField::from_vec(vec![markdown.as_bytes().to_vec()]));
        let mut v = plugin_value(tag, "text", Vec::new());
        v.set_tensor(t);
        self.0.add_summary(summary(vec![v]), step);
    }

    /// A PNG under `tag` in the Images dashboard.
    pub fn image(&mut self, tag: &str, png: Vec<u8>, (width, height): (u32, u32), step: usize) {
        let mut img = Summary_Image::new();
        img.set_width(width as i32);
        img.set_height(height as i32);
        img.set_colorspace(3);
        img.set_encoded_image_string(png);
        let mut v = Summary_Value::new();
        v.set_tag(tag.into());
        v.set_image(img);
        self.0.add_summary(summary(vec![v]), step);
        self.0.flush();
    }

    /// The resolved config: every leaf as a hyperparameter of this run (the HParams
    /// dashboard, against the `metrics` tags), and the whole file as text.
    pub fn config(&mut self, cfg: &Config, metrics: &[&str]) {
        let flat = cfg.leaves();
        let hparams: HashMap<String, Value> = flat.iter().map(|(k, v)| (k.clone(), hparam(v))).collect();
        let infos = flat.keys().map(|k| {
            let mut h = HParamInfo::new();
            h.set_name(k.clone());
            h
        });
        let metric_infos = metrics.iter().map(|tag| {
            let mut name = MetricName::new();
            name.set_tag((*tag).into());
            let mut m = MetricInfo::new();
            m.set_name(name);
            m
        });
        let mut experiment = Experiment::new();
        experiment.set_hparam_infos(RepeatedField::from_iter(infos));
        experiment.set_metric_infos(RepeatedField::from_iter(metric_infos));
        let mut start = SessionStartInfo::new();
        start.set_hparams(hparams);
        let mut end = SessionEndInfo::new();
        end.set_status(Status::STATUS_SUCCESS);
        let pack = |f: &dyn Fn(&mut HParamsPluginData)| {
            let mut d = HParamsPluginData::new();
            f(&mut d);
            d.write_to_bytes().unwrap_or_default()
        };
        let values = vec![
            plugin_value("_hparams_/experiment", "hparams", pack(&|d| d.set_experiment(experiment.clone()))),
            plugin_value("_hparams_/session_start_info", "hparams", pack(&|d| d.set_session_start_info(start.clone()))),
            plugin_value("_hparams_/session_end_info", "hparams", pack(&|d| d.set_session_end_info(end.clone()))),
        ];
        self.0.add_summary(summary(values), 0);
        self.text("config", &format!("```yaml\n{}```", cfg.to_yaml()), 0);
        self.0.flush();
    }

    pub fn flush(&mut self) {
        self.0.flush();
    }
}
