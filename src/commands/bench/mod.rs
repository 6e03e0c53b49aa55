//! `radarmoseve bench`: training steps, inference, neighbour backends and the data loader,
//! timed as medians after a warm-up, with peak memory and achieved GFLOP/s.

mod trace;

pub use trace::TraceSummary;

use crate::config::{Config, EveEstimate, EveHead};
use crate::data::loader::{batches, EpochPlan, Shard};
use crate::data::pairs::eve_pairs;
use crate::data::sampling::SampleSpec;
use crate::data::synth::{generate, uniform_frames, Difficulty, Preset, SynthParams};
use crate::data::{Frame, Split};
use crate::loss::{eve_objective_loss, mos_loss};
use crate::model::{level_channels, EveOutput, Model, Trace};
use crate::neighbours::{FpsStart, NeighbourBackend, NeighbourSearch};
use crate::predict::{Deployable, Stream};
use crate::task::Task;
use crate::train::optim::Adam;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;
use tch::{Device, Kind, Tensor};

#[derive(Debug, Clone, Serialize)]
pub struct BenchRow {
    pub name: String,
    pub median_s: f64,
    pub runs: usize,
    /// Peak resident memory of the process during the measurement (GB), where readable.
    pub peak_rss_gb: Option<f64>,
    pub gflop: Option<f64>,
    pub gflops_per_s: Option<f64>,
    /// Throughput for the data loader (samples/s).
    pub samples_per_s: Option<f64>,
    /// The stream's frames per second (1 / the median frame).
    pub frames_per_s: Option<f64>,
    /// The profiled run's numbers, where `--profile` asked and the trace could be read.
    pub profile: Option<TraceSummary>,
}

/// A benchmark's measurement: the median time, the peak memory and, where asked, the profile.
struct Timing {
    median_s: f64,
    peak_rss_gb: Option<f64>,
    profile: Option<TraceSummary>,
}

/// Knobs of a benchmark run.
#[derive(Debug, Clone)]
pub struct BenchOptions {
    pub runs: usize,
    /// Where the model benchmarks run (the config's `device`).
    pub device: Device,
    /// A folder for one profiled run of each benchmark after its timing: libtorch's
    /// operator profiler, as a Chrome trace per benchmark and its summary beside it.
    pub profile: Option<PathBuf>,
    /// Largest N for the neighbour benchmarks.
    pub max_points: i64,
    /// One group only; all of them when `None`.
    pub only: Option<Group>,
    pub cfg: Config,
}

/// The benchmark groups; `eve`, `mos` and `inference` are the ones the reference times too.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Group {
    Eve,
    Mos,
    Inference,
    Stream,
    Neighbours,
    Loader,
}

/// Resets the kernel's peak-RSS counter so that the next reading is this measurement's.
fn reset_peak() {
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

fn peak_rss_gb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let kb: f64 = status.lines().find(|l| l.starts_with("VmHWM:"))?.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0 / 1024.0)
}

/// The median time of `runs` calls of `f` after a warm-up, and the peak memory; then,
/// where `opts.profile` asks, one more call under the profiler into `<profile>/<tag>.json`,
/// summarised into `<profile>/<tag>.md`.
fn time(opts: &BenchOptions, tag: &str, mut f: impl FnMut()) -> Timing {
    let sync = || {
        if let Device::Cuda(i) = opts.device {
            tch::Cuda::synchronize(i as i64);
        }
    };
    f(); // warm-up
    sync();
    reset_peak();
    let mut times: Vec<f64> = (0..opts.runs.max(1))
        .map(|_| {
            let t = Instant::now();
            f();
            sync();
            t.elapsed().as_secs_f64()
        })
        .collect();
    times.sort_by(f64::total_cmp);
    let (median_s, peak_rss_gb) = (times[times.len() / 2], peak_rss_gb());
    let profile = opts.profile.as_ref().and_then(|dir| {
        let path = dir.join(format!("{tag}.json"));
        profiled(&path, || {
            f();
            sync();
        });
        summarise(&path, tag)
    });
    Timing { median_s, peak_rss_gb, profile }
}

/// The trace's summary, also written beside it; `None`, said why, where it cannot be read
/// (no profiler shim, or a trace libtorch did not write).
fn summarise(trace: &Path, tag: &str) -> Option<TraceSummary> {
    let summary = match TraceSummary::read(trace) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("bench: no profile summary of {tag}: {e:#}");
            return None;
        }
    };
    let md = trace.with_extension("md");
    if let Err(e) = std::fs::write(&md, summary.markdown(&trace.display().to_string(), 40)) {
        eprintln!("bench: cannot write {}: {e}", md.display());
    }
    eprintln!("bench: profile of {tag} in {}, summarised in {}", trace.display(), md.display());
    Some(summary)
}

/// Whether the profiler shim was built.
pub const PROFILER: bool = cfg!(torch_profiler);

/// A running libtorch operator profiler, ended (and its trace written) when dropped, so
/// that a panicking timed closure still ends it.
#[cfg(torch_profiler)]
struct Profiler(*mut std::ffi::c_void);

#[cfg(torch_profiler)]
impl Drop for Profiler {
    fn drop(&mut self) {
        use crate::ffi::profile as ffi;
        // SAFETY: a handle from rmp_profile_begin, ended once, here.
        if unsafe { ffi::rmp_profile_end(self.0) } != 0 {
            eprintln!("bench: the profile was not written: {}", crate::ffi::last_error(ffi::rmp_last_error));
        }
    }
}

/// Runs `f` under libtorch's operator profiler, which writes a Chrome trace to `path`.
#[cfg(torch_profiler)]
fn profiled(path: &Path, f: impl FnOnce()) {
    use crate::ffi::profile as ffi;
    let c = std::ffi::CString::new(path.to_string_lossy().as_bytes()).expect("a path without NUL");
    // SAFETY: the path outlives the call, which copies it.
    let handle = unsafe { ffi::rmp_profile_begin(c.as_ptr()) };
    if handle.is_null() {
        eprintln!("bench: cannot profile: {}; running unprofiled", crate::ffi::last_error(ffi::rmp_last_error));
        return f();
    }
    let _profiler = Profiler(handle);
    f();
}

#[cfg(not(torch_profiler))]
fn profiled(_: &Path, f: impl FnOnce()) {
    eprintln!("bench: this build has no profiler shim; running unprofiled");
    f();
}

/// Forward FLOPs (multiply-adds × 2) of the matrix products of one network at batch `b`.
pub fn forward_gflop(cfg: &Config, task: Task, b: i64) -> f64 {
    let net = cfg.net();
    let m = &cfg.model;
    let (d, k) = (m.transformer_dim as f64, m.nneighbor as f64);
    let lin = |rows: f64, i: f64, o: f64| 2.0 * rows * i * o;
    let attention = |n: f64, kk: f64, dp: f64, deep: bool| {
        let per_point = lin(1.0, dp, d) * 2.0 + 3.0 * lin(1.0, d, d) + lin(1.0, d, dp);
        let per_pair = lin(1.0, 3.0, d) + lin(1.0, d, d) * if deep { 2.0 } else { 1.0 } + 2.0 * lin(1.0, d, d);
        n * per_point + n * kk * per_pair
    };
    let dilated = |n: f64| (2.0 * k).min(n).div_euclid(2.0).max(1.0);
    let ball = |n: f64| k.min(n).max(1.0);
    let n0 = cfg.num_point as f64;
    let mut frame = lin(n0, 4.0, 32.0) + lin(n0, 32.0, 32.0) + attention(n0, ball(n0), 32.0, false);
    for i in 0..m.nblocks {
        let n = net.level_points(i + 1) as f64;
        let c = level_channels(i + 1) as f64;
        frame += lin(n * k, c / 2.0 + 3.0, c) + lin(n * k, c, c);
        let kk = if i == 0 { ball(n) } else { dilated(n) };
        frame += attention(n, kk, c, false);
    }
    let top_n = net.level_points(m.nblocks) as f64;
    let top_c = level_channels(m.nblocks) as f64;
    let mut total = 2.0 * frame + attention(top_n, dilated(top_n), top_c, task == Task::Mos);
    match task {
        Task::Eve => total += lin(1.0, top_c, 256.0) + lin(1.0, 256.0, 64.0) + lin(1.0, 64.0, 1.0),
        Task::Mos => {
            total += lin(top_n, top_c, 512.0) + lin(top_n, 512.0, 512.0) + lin(top_n, 512.0, top_c);
            total += attention(top_n, dilated(top_n), top_c, false);
            for i in 0..m.nblocks {
                let level = m.nblocks - i - 1;
                let n = net.level_points(level) as f64;
                let (coarse, fine) = (level_channels(level + 1) as f64, level_channels(level) as f64);
                total += lin(net.level_points(level + 1) as f64, coarse, fine) + lin(n, fine, fine);
                total += attention(n, if level == 0 { ball(n) } else { dilated(n) }, fine, false);
            }
            total += lin(n0, 32.0, 64.0) + lin(n0, 64.0, 64.0) + lin(n0, 64.0, 2.0);
        }
    }
    total * b as f64 / 1e9
}

fn row(name: &str, timing: Timing, runs: usize, gflop: Option<f64>) -> BenchRow {
    BenchRow {
        name: name.into(),
        median_s: timing.median_s,
        runs,
        peak_rss_gb: timing.peak_rss_gb,
        gflop,
        gflops_per_s: gflop.map(|g| g / timing.median_s),
        samples_per_s: None,
        frames_per_s: None,
        profile: timing.profile,
    }
}

fn train_step(opts: &BenchOptions, task: Task) -> BenchRow {
    let cfg = &opts.cfg;
    let dev = opts.device;
    tch::manual_seed(cfg.seed);
    let model = Model::new(task, &cfg.net(), dev);
    let mut opt = Adam::new(&model.vs, cfg.weight_decay);
    let b = 4;
    let (x1, x2) = (uniform_frames(b, cfg.num_point).to_device(dev), uniform_frames(b, cfg.num_point).to_device(dev));
    let (x1, x2) = match task {
        Task::Eve => (x1, x2),
        Task::Mos => {
            let d =
                Deployable::new(Model::new(Task::Eve, &cfg.net(), dev), Model::new(Task::Mos, &cfg.net(), dev), cfg);
            tch::no_grad(|| mos_inputs(&d, &x1, &x2))
        }
    };
    let seg = Tensor::randint(2, [b, cfg.num_point], (Kind::Int64, dev));
    let speed = Tensor::rand([b, 1], (Kind::Float, dev)) * 15.0;
    let timing = time(opts, &format!("{task}_step"), || {
        let out = model.forward(&x1, &x2, true, &mut Trace::off());
        let loss = match task {
            Task::Eve => eve_objective_loss(&out, &speed, &x1, &seg, 1.0).total,
            Task::Mos => mos_loss(&out, &seg, None),
        };
        opt.zero_grad();
        loss.backward();
        opt.step(1e-3);
    });
    // Backward costs about twice the forward's products.
    row(&format!("{task} training step, batch {b}"), timing, opts.runs, Some(3.0 * forward_gflop(cfg, task, b)))
}

fn inference(opts: &BenchOptions) -> BenchRow {
    let cfg = &opts.cfg;
    let dev = opts.device;
    let d = Deployable::new(Model::new(Task::Eve, &cfg.net(), dev), Model::new(Task::Mos, &cfg.net(), dev), cfg);
    let (x1, x2) = (uniform_frames(1, cfg.num_point).to_device(dev), uniform_frames(1, cfg.num_point).to_device(dev));
    let timing = time(opts, "inference", || {
        tch::no_grad(|| {
            let (c1, c2) = mos_inputs(&d, &x1, &x2);
            let _ = d.mos(&c1, &c2);
        })
    });
    let gflop = forward_gflop(cfg, Task::Eve, 1) + forward_gflop(cfg, Task::Mos, 1);
    row("inference EVE + MOS, batch 1", timing, opts.runs, Some(gflop))
}

/// MOS's inputs from two frames as the deployment makes them, both compensated with the
/// current frame's EVE estimate, with the ego motion's columns where MOS takes them (its
/// static weights, where it takes those, of the current frame's points for both).
fn mos_inputs(d: &Deployable, x1: &Tensor, x2: &Tensor) -> (Tensor, Tensor) {
    let e = EveOutput::of(&d.eve(x1, x2));
    (d.mos_input(x1, &e, x1), d.mos_input(x2, &e, x2))
}

/// One frame through the streaming predictor once its ring is full: each network's
/// encoder once and its two-frame half once (frames per second = 1 / the time).
fn stream(opts: &BenchOptions) -> Vec<BenchRow> {
    let cfg = &opts.cfg;
    let eve = Model::new(Task::Eve, &cfg.net(), opts.device);
    let mos = Model::new(Task::Mos, &cfg.net(), opts.device);
    let net = Deployable::new(eve, mos, cfg);
    // The selection's cost does not depend on what it learned: an untrained one costs
    // what a fitted one does.
    let selects = cfg.model.eve_estimate == EveEstimate::Selection;
    let net = if selects {
        let sets = crate::predict::selection::sets(cfg);
        net.with_selector(crate::egomotion::select::Selector::untrained(sets, 0.5).on(opts.device))
    } else {
        net
    };
    let a = cfg.data.frame_interval as usize;
    let frame = |number: u32| Frame {
        number,
        points: crate::points::tensor_to_points(&uniform_frames(1, cfg.num_point).squeeze_dim(0)),
        labels: None,
        ego_speed: None,
    };
    let mut s = Stream::new(&net, cfg.num_point as usize, a, opts.device);
    for number in 0..2 * a as u32 {
        s.push(&frame(number));
    }
    let mut next = 2 * a as u32;
    let timing = time(opts, "stream", || {
        s.push(&frame(next));
        next += 1;
    });
    let head = match cfg.model.eve_head {
        EveHead::Regress => "the paper's EVE head",
        EveHead::DopplerFit => "the Doppler-fit EVE head",
    };
    let estimate = if selects { ", the learned selection on the whole frame" } else { "" };
    let mut stream_row = row(
        &format!("stream: one frame (EVE + MOS, each frame encoded once; {head}{estimate}; {})", cfg.precision),
        timing,
        opts.runs,
        None,
    );
    stream_row.frames_per_s = Some(1.0 / stream_row.median_s);
    let mut rows = vec![stream_row];
    if selects {
        rows.push(selection(opts, &frame(next).points));
    }
    rows
}

/// The learned selection alone on one frame: its cost in the stream.
fn selection(opts: &BenchOptions, points: &[[f32; 4]]) -> BenchRow {
    use crate::predict::selection;
    let ready = crate::egomotion::select::Selector::untrained(selection::sets(&opts.cfg), 0.5).on(opts.device);
    let full = selection::frame_points(points, opts.cfg.data.doppler).to_device(opts.device);
    let estimate = crate::model::EgoEstimate { speed: 8.0, sigma: None, lateral: Some(0.0), lateral_sigma: None };
    let network = crate::model::EveOutput::repeated(estimate, 1, opts.device);
    let timing = time(opts, "selection", || {
        let _ = tch::no_grad(|| selection::estimate(&ready, &full, &network));
    });
    row(&format!("ego selection alone: one frame of {} points", points.len()), timing, opts.runs, None)
}

fn neighbours(opts: &BenchOptions) -> Vec<BenchRow> {
    let mut rows = Vec::new();
    let k = opts.cfg.model.nneighbor;
    let mut n = 512;
    while n <= opts.max_points {
        let x = uniform_frames(1, n).narrow(-1, 0, 3).contiguous();
        for backend in [NeighbourBackend::Torch, NeighbourBackend::Rust, NeighbourBackend::Native] {
            let nb = NeighbourSearch::new(backend, FpsStart::First);
            let timing = time(opts, &format!("neighbours_{backend:?}_{n}").to_lowercase(), || {
                let _ = nb.knn(&x, &x, k);
                let _ = nb.dilated_knn(&x, &x, k);
                let _ = nb.ball_query(&x, &x, 2.0, k);
                let _ = nb.fps(&x, n / 4);
            });
            rows.push(row(
                &format!("neighbours {backend:?} N={n} (kNN + dilated + ball + FPS N/4)").to_lowercase(),
                timing,
                opts.runs,
                None,
            ));
        }
        n *= 4;
    }
    rows
}

fn loader(opts: &BenchOptions) -> BenchRow {
    let ds = Arc::new(generate(&SynthParams::new(Preset::Road, Difficulty::Standard, 400, 1)).into_dataset());
    let pairs = eve_pairs(&ds, Split::Train, 10, 5, true).pairs;
    let spec = SampleSpec {
        num_point: opts.cfg.num_point as usize,
        augment: None,
        compensation: None,
        evidence: None,
        static_weights: None,
        doppler: opts.cfg.data.doppler,
    };
    let mut samples = 0;
    let t = Instant::now();
    for epoch in 0..3 {
        let plan = EpochPlan {
            pairs: pairs.clone(),
            batch_size: 4,
            drop_last: true,
            shuffle: true,
            seed: 1,
            epoch,
            shard: Shard::WHOLE,
        };
        samples += batches(ds.clone(), spec.clone(), plan).map(|b| b.frames.len()).sum::<usize>();
    }
    let secs = t.elapsed().as_secs_f64();
    BenchRow {
        name: format!("data loader, {} points per frame", opts.cfg.num_point),
        median_s: secs / samples as f64,
        runs: samples,
        peak_rss_gb: None,
        gflop: None,
        gflops_per_s: None,
        samples_per_s: Some(samples as f64 / secs),
        frames_per_s: None,
        profile: None,
    }
}

pub fn run(opts: &BenchOptions) -> Vec<BenchRow> {
    let wanted = |g: Group| opts.only.is_none_or(|o| o == g);
    let mut rows = Vec::new();
    // int8 is for inference: its products would run in float32 under autograd.
    let trains = opts.cfg.precision != crate::config::Precision::Int8;
    if !trains && (wanted(Group::Eve) || wanted(Group::Mos)) {
        eprintln!("bench: precision int8 is for inference only; the training steps are not timed");
    }
    if trains && wanted(Group::Eve) {
        rows.push(train_step(opts, Task::Eve));
    }
    if trains && wanted(Group::Mos) {
        rows.push(train_step(opts, Task::Mos));
    }
    if wanted(Group::Inference) {
        rows.push(inference(opts));
    }
    if wanted(Group::Stream) {
        rows.extend(stream(opts));
    }
    if wanted(Group::Neighbours) {
        rows.extend(neighbours(opts));
    }
    if wanted(Group::Loader) {
        rows.push(loader(opts));
    }
    rows
}

/// The rows as Markdown; a profiled run adds its op calls, `copy_` calls, products' share
/// and how many times the products' time the profiled call took.
pub fn table(rows: &[BenchRow]) -> String {
    let profiled = rows.iter().any(|r| r.profile.is_some());
    let mut out = String::from("| benchmark | median | peak RSS | GFLOP | GFLOP/s | samples/s | frames/s |");
    out += if profiled { " op calls | copy_ | products' share | ÷ products |\n" } else { "\n" };
    out += "|---|---|---|---|---|---|---|";
    out += if profiled { "---|---|---|---|\n" } else { "\n" };
    let opt = |v: Option<f64>, digits: usize| v.map_or("".to_string(), |x| format!("{x:.digits$}"));
    for r in rows {
        out.push_str(&format!(
            "| {} | {:.4} s | {} | {} | {} | {} | {} |",
            r.name,
            r.median_s,
            r.peak_rss_gb.map_or(String::new(), |g| format!("{g:.2} GB")),
            opt(r.gflop, 1),
            opt(r.gflops_per_s, 1),
            opt(r.samples_per_s, 0),
            opt(r.frames_per_s, 1)
        ));
        match (&r.profile, profiled) {
            (Some(p), _) => {
                // Blank where the row ran no matrix product (the neighbour search).
                let (share, ratio) = p.products_ratio().map_or((String::new(), String::new()), |r| {
                    (format!("{:.1} %", 100.0 * p.products_ms / p.span_ms), format!("{r:.2}×"))
                });
                out += &format!(" {} | {} | {share} | {ratio} |", p.op_calls, p.copy_calls)
            }
            (None, true) => out += "  |  |  |  |",
            (None, false) => {}
        }
        out += "\n";
    }
    out
}

/// `radarmoseve bench`: sets up the runtime, runs the rows and prints them.
pub fn command(
    json: bool,
    runs: usize,
    max_points: i64,
    only: Option<Group>,
    profile: Option<std::path::PathBuf>,
    cfg: Config,
) -> anyhow::Result<()> {
    let device = crate::device::init_runtime(&cfg.runtime(), 0)?;
    if let Some(dir) = &profile {
        crate::fsutil::ensure_new(dir)?;
        std::fs::create_dir_all(dir)?;
    }
    let opts = BenchOptions { runs, device, profile, max_points, only, cfg };
    let cfg = &opts.cfg;
    eprintln!(
        "bench: {} on {}, {} threads, D = {}, K = {}, N = {}, {}, allocator cache {}, fused attention {}",
        crate::device::device_name(device),
        crate::commands::info::machine(),
        tch::get_num_threads(),
        cfg.model.transformer_dim,
        cfg.model.nneighbor,
        cfg.num_point,
        cfg.precision,
        cfg.allocator_cache,
        if cfg.fused_attention && crate::ops::FUSED { "on" } else { "off" },
    );
    let rows = run(&opts);
    let (hits, misses, _) = crate::device::block_cache_stats();
    if hits + misses > 0 {
        eprintln!("bench: the block cache served {hits} of {} large allocations", hits + misses);
    }
    if json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
    } else {
        print!("{}", table(&rows));
    }
    Ok(())
}

/// `radarmoseve bench`: times training steps, inference, neighbour backends and the
/// loader (default model size).
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Print JSON instead of the table.
    #[arg(long)]
    json: bool,
    /// Timed runs per benchmark, after one warm-up.
    #[arg(long, default_value_t = 3)]
    runs: usize,
    /// Largest N of the neighbour-search benchmarks (512, 2048, 8192, …).
    #[arg(long, default_value_t = 8192)]
    max_points: i64,
    /// Only this group (scripts/bench_pairs.py runs each in its own process).
    #[arg(long, value_enum)]
    only: Option<Group>,
    /// Also profile one run of each benchmark with libtorch's operator profiler into
    /// this new folder, each trace summarised beside it (`<row>.md`) and in the table.
    #[arg(long)]
    profile: Option<PathBuf>,
    #[command(flatten)]
    cfg: crate::config::ConfigArgs,
}

impl Args {
    pub fn run(self) -> anyhow::Result<()> {
        command(self.json, self.runs, self.max_points, self.only, self.profile, self.cfg.load()?)
    }
}
