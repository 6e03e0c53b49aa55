//! TorchScript export of a run's best models, traced through libtorch: `eve.pt`, `mos.pt`
//! and the deployable `moseve.pt` (three raw frames → ego speed and per-point logits), the
//! streaming pieces `stream_*.pt` (each network's per-frame and two-frame halves, and the
//! ego estimate from the whole frame: the learned selection's where the run has one), and
//! `stream.pt`, the module a robot loads: one raw frame of any size at a time → ego
//! speed, σ and every input point's moving probability, with the resampling, the ring of
//! past frames and the compensation inside.
//!
//! The traced graphs use the `torch` neighbour backend and FPS from the first point, so
//! they are self-contained and deterministic. Tracing fixes the networks' shapes: their
//! inputs are `1×N×4` with N = `num_point` of the run, to which `stream.pt` resamples;
//! `stream_select.pt` reads no shape back into Rust and takes any number of points. Every file carries `radarmoseve.json` (N, a, the model's sizes, the config's hash,
//! the project's version) as a TorchScript extra file.

use crate::model::{EveOutput, Level};
use crate::neighbours::NeighbourBackend;
use crate::predict::Deployable;
use crate::progress::Progress;
use crate::run::RunDir;
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};
use tch::{CModule, Device, Kind, Tensor};

/// A frame of `n` uniformly random points to trace with.
fn example(n: i64, seed: i64) -> Tensor {
    tch::manual_seed(seed);
    crate::data::synth::uniform_frames(1, n)
}

/// Traces `f` on `inputs` into `path`, one step of `bar`.
fn trace_to(
    bar: &Progress,
    path: &Path,
    name: &str,
    inputs: &[Tensor],
    f: &mut dyn FnMut(&[Tensor]) -> Vec<Tensor>,
) -> Result<()> {
    let module = tch::no_grad(|| CModule::create_by_tracing(name, "forward", inputs, &mut |x: &[Tensor]| f(x)))
        .with_context(|| format!("tracing {name}"))?;
    save(&module, path)?;
    bar.advance();
    Ok(())
}

/// Whether modules are serialised in memory (`ffi/module.cpp`), so that a failed write is
/// an error; without the shim libtorch writes the file itself, and a full disk then ends
/// the process inside libtorch.
pub const SAVES_IN_MEMORY: bool = cfg!(module_bytes);

#[cfg(module_bytes)]
fn save(module: &CModule, path: &Path) -> Result<()> {
    crate::fsutil::write_atomic(path, &module_bytes(module)?)
}

#[cfg(not(module_bytes))]
fn save(module: &CModule, path: &Path) -> Result<()> {
    crate::fsutil::replace_atomic(path, |tmp| {
        module.save(tmp).with_context(|| format!("cannot write {}", tmp.display()))
    })
}

/// What `module` saves to, serialised in memory.
#[cfg(module_bytes)]
fn module_bytes(module: &CModule) -> Result<Vec<u8>> {
    use crate::ffi::module as ffi;
    // tch keeps the torch::jit::Module pointer as CModule's one field and has no accessor.
    const _: () = assert!(std::mem::size_of::<CModule>() == std::mem::size_of::<*const std::ffi::c_void>());
    // SAFETY: CModule is a struct of exactly that one pointer (asserted above), so its first
    // word is the handle; the module lives for the call, which only reads it.
    let handle = unsafe { *(module as *const CModule as *const *const std::ffi::c_void) };
    let (mut bytes, mut len) = (std::ptr::null_mut(), 0usize);
    // SAFETY: `handle` is a live module and both out-pointers are valid for writes.
    if unsafe { ffi::rmm_module_bytes(handle, &mut bytes, &mut len) } != 0 {
        bail!("cannot serialise the traced module: {}", crate::ffi::last_error(ffi::rmm_last_error));
    }
    // SAFETY: on success `bytes` holds `len` bytes that nothing else owns; they are copied
    // out, then freed once.
    let out = unsafe { std::slice::from_raw_parts(bytes, len) }.to_vec();
    // SAFETY: allocated by the shim's malloc, freed once.
    unsafe { ffi::rmm_free(bytes) };
    Ok(out)
}

/// The files an export writes, the whole models and the streaming pieces.
const MODELS: [&str; 4] = ["eve.pt", "mos.pt", "moseve.pt", "stream.pt"];
const STREAM: [&str; 6] = [
    "stream_eve_encode",
    "stream_eve_decode",
    "stream_select",
    "stream_mos_encode",
    "stream_mos_decode",
    "stream_threshold",
];

/// Writes `eve.pt`, `mos.pt`, `moseve.pt` and the streaming pieces into `out` (default:
/// `<run>/export`). Existing files are replaced only with `force`. All or nothing: every
/// file is made in a temporary folder beside `out` and moved in only when all of them
/// are, so a failure (a full disk) leaves `out` as it was.
/// `overrides` change the run's config for the modules, as `infer`'s do for its data
/// (`data.doppler=horizontal` for a radar whose Doppler is horizontal); the modules'
/// metadata names them.
pub fn export(run_dir: &Path, out: Option<&Path>, force: bool, overrides: &[String]) -> Result<Vec<PathBuf>> {
    let (run, cfg) = RunDir::open(run_dir, overrides)?;
    // A stage still training rewrites the checkpoints being exported (and, by default,
    // the run folder is where the export goes): the run's own lock says so.
    let _lock = run.lock()?;
    let out = out.map_or_else(|| run.root.join("export"), Path::to_path_buf);
    crate::fsutil::ensure_apart_from_data(&out, Path::new(&cfg.data_path), "export")?;
    crate::fsutil::ensure_outside_datasets(&out, "export")?;
    let names: Vec<String> =
        MODELS.iter().map(|m| m.to_string()).chain(STREAM.iter().map(|n| format!("{n}.pt"))).collect();
    if let Some(p) = names.iter().map(|n| out.join(n)).find(|p| p.exists() && !force) {
        bail!("{} exists; pass --force to replace it", p.display());
    }
    let d = Deployable::from_run(&cfg, &run, NeighbourBackend::Torch, Device::Cpu)?;
    let stage = crate::fsutil::temp_path(&out);
    let _ = std::fs::remove_dir_all(&stage);
    std::fs::create_dir_all(&stage).with_context(|| format!("cannot create {}", stage.display()))?;
    let meta = metadata(&cfg, &run, overrides)?;
    // Nine traced modules, then the assembly of moseve.pt and stream.pt.
    let bar = Progress::new("export", 10, "steps", true);
    let made = write_models(&d, cfg.num_point, &stage, &bar)
        .and_then(|()| assemble(&stage, &meta))
        .inspect(|()| bar.advance())
        .and_then(|()| move_in(&stage, &out, &names));
    let _ = std::fs::remove_dir_all(&stage);
    made.with_context(|| format!("cannot export into {} (nothing there was changed)", out.display()))?;
    Ok(names.iter().map(|n| out.join(n)).collect())
}

/// Traces every model into `dir`.
fn write_models(d: &Deployable, n: i64, dir: &Path, bar: &Progress) -> Result<()> {
    let ex: Vec<Tensor> = (0..3).map(|i| example(n, 100 + i)).collect();
    let xy: Vec<Tensor> = ex.iter().map(|x| d.to_xy_plane(x)).collect();
    // An estimate as MOS's encoder takes it: either head's width, or the selection's.
    let estimate = tch::no_grad(|| selected(d, &ex[0], &d.eve(&xy[0], &xy[1])));
    export_stream(d, &ex, &estimate, dir, bar)?;
    trace_to(bar, &dir.join(MODELS[0]), "eve", &xy[..2], &mut |x| vec![d.eve(&x[0], &x[1])])?;
    // mos.pt takes compensated frames, with the ego motion's columns where MOS takes them
    // (the evidence, the static weights).
    let eve = EveOutput::of(&estimate);
    let mos_in: Vec<Tensor> = tch::no_grad(|| xy[..2].iter().map(|x| d.with_ego_inputs(x, &eve, x)).collect());
    trace_to(bar, &dir.join(MODELS[1]), "mos", &mos_in, &mut |x| vec![d.mos(&x[0], &x[1])])?;
    // A traced method returns one tensor, so the whole is traced with speed and logits
    // packed side by side and wrapped by TorchScript into the (speed, logits) pair.
    trace_to(bar, &dir.join(PACKED), "moseve", &ex, &mut |x| {
        let (speed, logits) = d.forward(&x[0], &x[1], &x[2]);
        let (b, n, _) = logits.size3().unwrap();
        vec![Tensor::cat(&[logits, speed.unsqueeze(1).expand([b, n, 1], false)], -1)]
    })
}

/// The traced whole with speed and logits side by side, which `assemble` unpacks.
const PACKED: &str = "moseve-packed.pt";

/// What every exported file says of itself: enough to feed it and to know which run and
/// code made it.
fn metadata(cfg: &crate::config::Config, run: &RunDir, overrides: &[String]) -> Result<String> {
    let m = &cfg.model;
    Ok(serde_json::json!({
        "project": "radarmoseve",
        "version": env!("CARGO_PKG_VERSION"),
        "config_hash": crate::fsutil::content_hash(&run.config_path())?,
        // What the export changed of that config.
        "overrides": overrides,
        "num_point": cfg.num_point,
        "frame_interval": cfg.data.frame_interval,
        "transformer_dim": m.transformer_dim,
        "nneighbor": m.nneighbor,
        "nblocks": m.nblocks,
        "input_channels": ["x", "y", "z", "v"],
        "axes": "x right, y forward, z up (m); v the radial velocity (m/s), negative for a static point ahead of a forward-moving sensor",
        // How the modules read v: along the 3-D line of sight, or its horizontal component.
        "doppler": cfg.data.doppler,
        "eve_velocity": m.eve_velocity,
        "mos_velocity": m.mos_velocity,
        "mos_evidence": m.mos_evidence,
        "mos_static_weight": m.mos_static_weight,
        "mos_head": m.mos_head,
        "mos_threshold": cfg.baselines.mos_threshold,
        "eve_head": m.eve_head,
        "ego_motion": m.ego_motion,
        "eve_estimate": m.eve_estimate,
        // The σ output is the 1σ; this times it is the σ for 2σ and 3σ (heavy tails).
        "sigma_tail": run.selector()?.filter(|_| m.eve_estimate == crate::config::EveEstimate::Selection).map_or(1.0, |s| s.scorer.tail),
        "sampling": "stream.pt: point floor(i*N/num_point) for slot i",
    })
    .to_string())
}

/// Moves the finished files from `stage` into `out`: the whole folder where `out` is new,
/// else file by file (each rename atomic), so that other files in `out` stay.
fn move_in(stage: &Path, out: &Path, names: &[String]) -> Result<()> {
    let _ = std::fs::remove_file(stage.join(PACKED));
    if !out.exists() {
        return std::fs::rename(stage, out)
            .with_context(|| format!("cannot move {} to {}", stage.display(), out.display()));
    }
    for n in names {
        let (from, to) = (stage.join(n), out.join(n));
        std::fs::rename(&from, &to).with_context(|| format!("cannot move {} to {}", from.display(), to.display()))?;
    }
    Ok(())
}

/// A frame's levels as one tensor `1×R×W`: every level's rows `[xyz | feats]`, one after
/// the other, zero-padded to the widest level (a traced method returns one tensor).
fn pack(levels: &[Level]) -> Tensor {
    let width = levels.iter().map(|l| 3 + l.feats.size()[2]).max().unwrap_or(3);
    let rows: Vec<Tensor> = levels
        .iter()
        .map(|l| {
            let r = Tensor::cat(&[l.xyz.to_kind(Kind::Float), l.feats.to_kind(Kind::Float)], -1);
            r.constant_pad_nd([0, width - r.size()[2]])
        })
        .collect();
    Tensor::cat(&rows, 1)
}

/// The levels of `pack`, given each level's (points, channels).
fn unpack(packed: &Tensor, shapes: &[(i64, i64)]) -> Vec<Level> {
    let mut start = 0;
    shapes
        .iter()
        .map(|&(n, c)| {
            let rows = packed.narrow(1, start, n);
            start += n;
            Level { xyz: rows.narrow(-1, 0, 3), feats: rows.narrow(-1, 3, c) }
        })
        .collect()
}

fn shapes(levels: &[Level]) -> Vec<(i64, i64)> {
    levels.iter().map(|l| (l.xyz.size()[1], l.feats.size()[2])).collect()
}

/// `stream_eve_encode.pt` (raw frame → packed levels), `stream_eve_decode.pt` (levels of t
/// and t − a → EVE output of t), `stream_select.pt` (every raw point of t and that
/// output → the ego estimate of t: the learned selection's in the Doppler-fit head's
/// layout with the head's static weights of the sample, or the output as it is),
/// `stream_mos_encode.pt` (raw sample, its frame's estimate and every raw point of the
/// frame, where the support comes from → packed levels of the compensated sample),
/// `stream_mos_decode.pt` (levels of t and t − a → logits of t), `stream_threshold.pt`
/// (every raw point of a frame and its estimate → each point's threshold logit under the
/// residual MOS head, zeros under the paper's; `Deployable::threshold_logits`).
fn export_stream(d: &Deployable, ex: &[Tensor], estimate: &Tensor, dir: &Path, bar: &Progress) -> Result<()> {
    let paths: Vec<PathBuf> = STREAM.iter().map(|n| dir.join(format!("{n}.pt"))).collect();
    let network = tch::no_grad(|| d.eve(&d.to_xy_plane(&ex[0]), &d.to_xy_plane(&ex[1])));
    let eve = EveOutput::of(estimate);
    let (eve_shapes, mos_shapes) = tch::no_grad(|| {
        let x = d.to_xy_plane(&ex[0]);
        (shapes(&d.eve.encode(&x)), shapes(&d.mos.encode(&d.mos_input(&x, &eve, &x))))
    });
    let eve_packed: Vec<Tensor> =
        tch::no_grad(|| ex[..2].iter().map(|p| pack(&d.eve.encode(&d.to_xy_plane(p)))).collect());
    let mos_packed: Vec<Tensor> = tch::no_grad(|| {
        ex[..2]
            .iter()
            .map(|p| {
                let x = d.to_xy_plane(p);
                pack(&d.mos.encode(&d.mos_input(&x, &eve, &x)))
            })
            .collect()
    });
    trace_to(bar, &paths[0], STREAM[0], &ex[..1], &mut |x| vec![pack(&d.eve.encode(&d.to_xy_plane(&x[0])))])?;
    trace_to(bar, &paths[1], STREAM[1], &eve_packed, &mut |x| {
        vec![d.eve.decode(&unpack(&x[0], &eve_shapes), Some(&unpack(&x[1], &eve_shapes)))]
    })?;
    trace_to(bar, &paths[2], STREAM[2], &[ex[0].shallow_clone(), network.shallow_clone()], &mut |x| {
        vec![selected(d, &x[0], &x[1])]
    })?;
    // The whole frame the support comes from, traced at another size than the sample's:
    // the graph reads none of its sizes.
    let whole = example(ex[0].size()[1] + 37, 103);
    let inputs = [ex[0].shallow_clone(), estimate.shallow_clone(), whole.shallow_clone()];
    trace_to(bar, &paths[3], STREAM[3], &inputs, &mut |x| {
        vec![pack(&d.mos.encode(&d.mos_input(&d.to_xy_plane(&x[0]), &EveOutput::of(&x[1]), &d.to_xy_plane(&x[2]))))]
    })?;
    trace_to(bar, &paths[4], STREAM[4], &mos_packed, &mut |x| {
        vec![d.mos.decode(&unpack(&x[0], &mos_shapes), Some(&unpack(&x[1], &mos_shapes)))]
    })?;
    trace_to(bar, &paths[5], STREAM[5], &[whole, estimate.shallow_clone()], &mut |x| {
        let frame = d.to_xy_plane(&x[0]);
        vec![d.threshold_logits(&frame, &EveOutput::of(&x[1])).unwrap_or_else(|| frame.select(-1, 0).zeros_like())]
    })?;
    Ok(())
}

/// The ego estimate of a frame from every raw point of it (`1×M×4`, any M) and the EVE
/// network's output: the learned selection's, packed, where the run has one.
fn selected(d: &Deployable, raw: &Tensor, network: &Tensor) -> Tensor {
    if !d.selects() {
        return network.shallow_clone();
    }
    d.estimate(&d.to_xy_plane(raw), EveOutput::of(network)).packed()
}

/// Builds `moseve.pt` and `stream.pt` from the traced pieces in a stage folder (argv 1)
/// and stamps every file with the metadata (argv 2); a Python file of its own, so that it
/// reads (and lints) as Python.
const ASSEMBLE: &str = include_str!("export_assemble.py");

fn assemble(stage: &Path, meta: &str) -> Result<()> {
    let python = crate::python::Python::find();
    // TorchScript compiles from source files, not from `python -c`. The script goes into a
    // private folder, never the output folder, and -I keeps every folder the user or an
    // attacker controls (the script's, the working one, PYTHONPATH) off the module path.
    // One folder per call: two exports in one process (threads) must not share it.
    static CALLS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let call = CALLS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let private = crate::fsutil::temp_path(&std::env::temp_dir().join(format!("radarmoseve-export-{call}")));
    let _ = std::fs::remove_dir_all(&private);
    std::fs::create_dir(&private).with_context(|| format!("cannot create {}", private.display()))?;
    let script = private.join("assemble.py");
    std::fs::write(&script, ASSEMBLE)?;
    let out = std::process::Command::new(&python.program).arg("-I").arg(&script).arg(stage).arg(meta).output();
    let _ = std::fs::remove_dir_all(&private);
    let out = out.with_context(|| format!("cannot run {} to assemble moseve.pt and stream.pt", python.describe()))?;
    if !out.status.success() {
        let why = String::from_utf8_lossy(&out.stderr);
        bail!("assembling moseve.pt and stream.pt with {} failed: {}", python.describe(), why.trim());
    }
    Ok(())
}

/// `radarmoseve export`: a run's best models as TorchScript (eve.pt, mos.pt, moseve.pt,
/// stream.pt and the streaming pieces).
#[derive(clap::Args, Debug)]
pub struct Args {
    #[arg(long)]
    run: PathBuf,
    /// Where to write them (default: <run>/export).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Replace existing files.
    #[arg(long)]
    force: bool,
    /// Overrides of the run's config for the modules, such as `data.doppler=horizontal`
    /// for a radar whose Doppler fits the static world better read so (`data calibrate`).
    overrides: Vec<String>,
}

impl Args {
    pub fn run(self) -> Result<()> {
        export(&self.run, self.out.as_deref(), self.force, &self.overrides)?
            .iter()
            .for_each(|p| println!("wrote {}", p.display()));
        Ok(())
    }
}
