//! Distributed data-parallel training on c10d's Gloo backend: two processes on 127.0.0.1,
//! launched with the variables torchrun sets. Every test bounds its time and kills what it
//! started.

mod common;

use radarmoseve::config::Config;
use radarmoseve::data::loader::{batches, EpochPlan, Shard};
use radarmoseve::data::pairs::eve_pairs;
use radarmoseve::data::sampling::SampleSpec;
use radarmoseve::data::Split;
use radarmoseve::distributed::{Cluster, DistributedConfig};
use radarmoseve::loss::eve_loss;
use radarmoseve::model::{Model, Trace};
use radarmoseve::task::Task;
use radarmoseve::train::optim::Adam;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tch::{Device, Tensor};

const TINY: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/tiny.yaml");
/// Generous bounds on a 2-core machine where both ranks share the cores.
const RUN_LIMIT: Duration = Duration::from_secs(240);

/// The processes of one launch, killed if a test ends before they do.
struct Ranks {
    children: Vec<Child>,
    logs: Vec<PathBuf>,
}

impl Drop for Ranks {
    fn drop(&mut self) {
        for c in &mut self.children {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

impl Ranks {
    /// Waits for rank `r` alone; panics with the logs past `limit`.
    fn wait_rank(&mut self, r: usize, limit: Duration) -> std::process::ExitStatus {
        let deadline = Instant::now() + limit;
        loop {
            if let Some(status) = self.children[r].try_wait().unwrap() {
                return status;
            }
            if Instant::now() > deadline {
                panic!("rank {r} still running after {limit:?}:\n{}", self.text());
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// Waits for every rank; panics with the logs past `limit`.
    fn wait(mut self, limit: Duration) -> Vec<(bool, String)> {
        let deadline = Instant::now() + limit;
        let mut status = vec![None; self.children.len()];
        while status.iter().any(Option::is_none) {
            for (i, c) in self.children.iter_mut().enumerate() {
                if status[i].is_none() {
                    status[i] = c.try_wait().unwrap().map(|s| s.success());
                }
            }
            if Instant::now() > deadline {
                panic!("ranks still running after {limit:?}:\n{}", self.text());
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        status.into_iter().zip(self.logs()).map(|(s, l)| (s.unwrap(), l)).collect()
    }

    fn logs(&self) -> Vec<String> {
        self.logs.iter().map(|p| std::fs::read_to_string(p).unwrap_or_default()).collect()
    }

    fn text(&self) -> String {
        self.logs().iter().enumerate().map(|(r, l)| format!("--- rank {r}\n{l}")).collect()
    }
}

/// A free port on the loopback address (the kernel picks it).
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// Starts `program args` as ranks 0..world with torchrun's variables, one thread each.
fn launch(program: &Path, args: &[String], world: usize, dir: &Path, tag: &str, env: &[(&str, &str)]) -> Ranks {
    let port = free_port().to_string();
    let mut ranks = Ranks { children: vec![], logs: vec![] };
    for rank in 0..world {
        let log = dir.join(format!("{tag}-rank{rank}.log"));
        let out = std::fs::File::create(&log).unwrap();
        let child = Command::new(program)
            .args(args)
            .env("RANK", rank.to_string())
            .env("LOCAL_RANK", rank.to_string())
            .env("WORLD_SIZE", world.to_string())
            .env("MASTER_ADDR", "127.0.0.1")
            .env("MASTER_PORT", &port)
            .env("OMP_NUM_THREADS", "1")
            .envs(env.iter().copied())
            .stdout(Stdio::from(out.try_clone().unwrap()))
            .stderr(Stdio::from(out))
            .spawn()
            .unwrap();
        ranks.children.push(child);
        ranks.logs.push(log);
    }
    ranks
}

fn train_args(data: &Path, out: &Path, extra: &[&str]) -> Vec<String> {
    let mut a = vec![
        "--config".to_string(),
        TINY.to_string(),
        format!("data_path={}", data.display()),
        format!("train.out_dir={}", out.display()),
        "num_threads=1".into(),
    ];
    a.extend(extra.iter().map(|s| s.to_string()));
    a
}

fn single(cmd: &str, args: &[String]) -> String {
    let out = Command::new(common::bin()).arg(cmd).args(args).output().unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{cmd} failed:\n{text}");
    text
}

fn all_succeed(results: &[(bool, String)]) {
    for (r, (ok, log)) in results.iter().enumerate() {
        assert!(ok, "rank {r} failed:\n{log}");
    }
}

fn metrics_lines(run: &Path) -> Vec<serde_json::Value> {
    let text = std::fs::read_to_string(run.join("metrics.jsonl")).unwrap_or_default();
    text.lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

fn skip_without_c10d() -> bool {
    !common::shim_built(radarmoseve::distributed::AVAILABLE, "the c10d shim (ffi/distributed.cpp, needs libgloo-dev)")
}

/// Every file under `dir`, relative, with TensorBoard's event files (named by host and
/// time) counted rather than named.
fn layout(dir: &Path) -> Vec<String> {
    let mut out = vec![];
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).unwrap().display().to_string();
                out.push(if rel.starts_with("tb/") { "tb/<event file>".into() } else { rel });
            }
        }
    }
    out.sort();
    out
}

// ---------------------------------------------------------------------------------------
// Gradient averaging, checked inside the ranks.

const WORKER_DATA: &str = "RADARMOSEVE_TEST_WORKER_DATA";
const WORKER_OUT: &str = "RADARMOSEVE_TEST_WORKER_OUT";

fn worker_config() -> Config {
    // Dropout off and FPS from the first point: a forward pass is a function of its batch,
    // so that a rank can recompute the other rank's gradient.
    let o = ["model.dropout=0", "model.fps_start=first", "device=cpu", "num_threads=1"].map(String::from);
    Config::load(Some(Path::new(TINY)), &o).unwrap()
}

/// Gradients of one batch, in name order.
fn gradients(model: &Model, x1: &Tensor, x2: &Tensor, seg: &Tensor, speed: &Tensor) -> Vec<(String, Tensor)> {
    for (_, p) in model.vs.variables() {
        let mut g = p.grad();
        if g.defined() {
            let _ = g.zero_();
        }
    }
    let out = model.forward(x1, x2, true, &mut Trace::off());
    eve_loss(&out, speed, x1, seg, 1.0).total.backward();
    parameters(model).into_iter().map(|(n, p)| (n, p.grad().copy())).collect()
}

/// The trainable parameters in name order.
fn parameters(model: &Model) -> Vec<(String, Tensor)> {
    let mut named: Vec<(String, Tensor)> =
        model.vs.variables().into_iter().filter(|(_, t)| t.requires_grad()).collect();
    named.sort_by(|a, b| a.0.cmp(&b.0));
    named
}

/// One rank of `two_ranks_average_gradients_exactly_and_keep_identical_replicas`: started
/// by that test with the launch variables set.
#[test]
#[ignore = "a rank process that the two-rank gradient test starts"]
fn gradient_worker() {
    let cfg = worker_config();
    let cluster = Cluster::from_env(&DistributedConfig::default()).unwrap();
    assert_eq!(cluster.world(), 2, "started as one of two ranks");
    let ds = Arc::new(radarmoseve::data::moseve::read(Path::new(&std::env::var(WORKER_DATA).unwrap())).unwrap());
    let pairs = eve_pairs(&ds, Split::Train, cfg.data.frame_interval, cfg.data.min_static_points, true).pairs;
    let spec = SampleSpec {
        num_point: cfg.num_point as usize,
        augment: None,
        compensation: None,
        evidence: None,
        static_weights: None,
        doppler: Default::default(),
    };
    let first_batch = |rank| {
        let plan = EpochPlan {
            pairs: pairs.clone(),
            batch_size: 2,
            drop_last: true,
            shuffle: true,
            seed: 7,
            epoch: 0,
            shard: Shard { rank, world: 2 },
        };
        batches(ds.clone(), spec.clone(), plan).next().unwrap()
    };
    tch::manual_seed(cfg.seed);
    let model = Model::new(Task::Eve, &cfg.net(), Device::Cpu);
    cluster.broadcast_variables(&model.vs).unwrap();
    // Both ranks' gradients computed here, then this rank's averaged over the group.
    let per_rank: Vec<_> = (0..2)
        .map(|r| {
            let b = first_batch(r);
            gradients(&model, &b.x1, &b.x2, &b.seg1, &b.speed)
        })
        .collect();
    let mine = first_batch(cluster.rank());
    let _ = gradients(&model, &mine.x1, &mine.x2, &mine.seg1, &mine.speed);
    cluster.average_gradients(&model.vs).unwrap();
    let averaged: Vec<(String, Tensor)> = parameters(&model).into_iter().map(|(n, p)| (n, p.grad())).collect();
    let expected = Tensor::cat(
        &(0..averaged.len()).map(|i| (&per_rank[0][i].1 + &per_rank[1][i].1).reshape([-1]) / 2.0).collect::<Vec<_>>(),
        0,
    );
    let got = Tensor::cat(&averaged.iter().map(|(_, g)| g.reshape([-1])).collect::<Vec<_>>(), 0);
    let rel = common::rel_err(&got, &expected);
    assert!(rel <= 1e-6, "averaged gradient off by {rel:e} (relative)");
    // Then steps of the trainer's own sequence, with dropout on and each rank's own batches.
    let mut opt = Adam::new(&model.vs, cfg.weight_decay);
    let plan = EpochPlan {
        pairs: pairs.clone(),
        batch_size: 2,
        drop_last: true,
        shuffle: true,
        seed: 8,
        epoch: 1,
        shard: cluster.shard(),
    };
    tch::manual_seed(100 + cluster.rank() as i64);
    for b in batches(ds.clone(), spec.clone(), plan).take(4) {
        opt.zero_grad();
        let out = model.forward(&b.x1, &b.x2, true, &mut Trace::off());
        eve_loss(&out, &b.speed, &b.x1, &b.seg1, 1.0).total.backward();
        cluster.average_gradients(&model.vs).unwrap();
        opt.step(1e-3);
        cluster.broadcast_buffers(&model.vs).unwrap();
    }
    let out = PathBuf::from(std::env::var(WORKER_OUT).unwrap()).join(format!("rank{}.safetensors", cluster.rank()));
    radarmoseve::weights::save(&model.vs, &out).unwrap();
    println!("worker: relative error {rel:e}");
}

#[test]
fn two_ranks_average_gradients_exactly_and_keep_identical_replicas() {
    if skip_without_c10d() {
        return;
    }
    let dir = common::tmpdir("dist-grad");
    let data = common::synth(&dir, 120, 5);
    let me = std::env::current_exe().unwrap();
    let args = common::worker_args("gradient_worker");
    let env = [(WORKER_DATA, data.to_str().unwrap()), (WORKER_OUT, dir.to_str().unwrap())];
    let results = launch(&me, &args, 2, &dir, "grad", &env).wait(RUN_LIMIT);
    all_succeed(&results);
    for (r, (_, log)) in results.iter().enumerate() {
        assert!(log.contains("1 passed"), "rank {r} ran no worker:\n{log}");
        log.lines().filter(|l| l.contains("worker: relative error")).for_each(|l| eprintln!("rank {r} {l}"));
    }
    let a = common::read(&dir.join("rank0.safetensors"));
    let b = common::read(&dir.join("rank1.safetensors"));
    assert_eq!(a.len(), b.len());
    assert!(a.len() > 10, "a model's worth of tensors");
    for (name, t) in &a {
        assert!(t.equal(&b[name]), "{name} differs between the replicas after 4 steps");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

// ---------------------------------------------------------------------------------------
// The real binary under a two-rank launch.

/// All float tensors of a checkpoint, flattened in name order.
fn flat_weights(path: &Path) -> Tensor {
    let mut named: Vec<(String, Tensor)> =
        common::read(path).into_iter().filter(|(_, t)| t.kind() == tch::Kind::Float).collect();
    named.sort_by(|a, b| a.0.cmp(&b.0));
    Tensor::cat(&named.iter().map(|(_, t)| t.reshape([-1])).collect::<Vec<_>>(), 0)
}

/// Equal within float tolerance where the loss is a mean over samples: the MSE. (The
/// Doppler term is a mean over the static points of the whole batch, which per-rank means
/// average only approximately, as with PyTorch's DDP.)
#[test]
fn two_ranks_of_batch_b_match_one_process_of_batch_2b_with_synchronised_batchnorm() {
    if skip_without_c10d() {
        return;
    }
    let dir = common::tmpdir("dist-equiv");
    let data = common::synth(&dir, 160, 6);
    let same = ["eve.epoch=1", "model.dropout=0", "model.fps_start=first", "train.doppler_loss_weight=0"];
    let one = train_args(&data, &dir.join("one"), &[&same[..], &["batch_size=4"]].concat());
    single("train-eve", &one);
    let two = train_args(
        &data,
        &dir.join("two"),
        &[&same[..], &["batch_size=2", "distributed.sync_batchnorm=true"]].concat(),
    );
    let results =
        launch(&common::bin(), &[&["train-eve".to_string()][..], &two].concat(), 2, &dir, "equiv", &[]).wait(RUN_LIMIT);
    all_succeed(&results);
    let checkpoint = |run: &str| dir.join(run).join("tiny/eve/last.safetensors");
    let rel = common::rel_err(&flat_weights(&checkpoint("two")), &flat_weights(&checkpoint("one")));
    assert!(rel < 1e-4, "after an epoch of 22 steps the two-rank weights differ from one process's by {rel:e}");
    let (m1, m2) = (metrics_lines(&dir.join("one/tiny")), metrics_lines(&dir.join("two/tiny")));
    let value = |m: &[serde_json::Value], k: &str| m[0][k].as_f64().unwrap_or_else(|| panic!("{k} in {m:?}"));
    let (l1, l2) = (value(&m1, "train_loss"), value(&m2, "train_loss"));
    assert!((l1 - l2).abs() <= 1e-6 * l1, "train loss {l1} vs {l2}");
    let (v1, v2) = (value(&m1, "val_mae"), value(&m2, "val_mae"));
    assert!((v1 - v2).abs() < 1e-4, "val MAE {v1} vs {v2}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_two_rank_pipeline_writes_the_single_process_run_folder() {
    if skip_without_c10d() {
        return;
    }
    let dir = common::tmpdir("dist-pipeline");
    let data = common::synth(&dir, 400, 9);
    let stages = ["eve.epoch=2", "mos.epoch=2"];
    single("pipeline", &train_args(&data, &dir.join("one"), &stages));
    let args = [&["pipeline".to_string()][..], &train_args(&data, &dir.join("two"), &stages)].concat();
    let results = launch(&common::bin(), &args, 2, &dir, "pipeline", &[]).wait(RUN_LIMIT);
    all_succeed(&results);
    let (one, two) = (dir.join("one/tiny"), dir.join("two/tiny"));
    assert_eq!(layout(&two), layout(&one), "the run folders hold the same files");
    let lines = metrics_lines(&two);
    let stages: Vec<(String, i64)> =
        lines.iter().map(|l| (l["stage"].as_str().unwrap().to_string(), l["epoch"].as_i64().unwrap())).collect();
    let want: Vec<(String, i64)> =
        [("eve", 1), ("eve", 2), ("mos", 1), ("mos", 2)].map(|(s, e)| (s.to_string(), e)).to_vec();
    assert_eq!(stages, want, "one metrics line per epoch, written once");
    assert!(lines.iter().all(|l| l["allreduce_ms_per_step"].as_f64().unwrap() > 0.0));
    // Every rank predicted its share, and the folder holds every frame's speed.
    let csv = |run: &Path| std::fs::read_to_string(run.join("velocity_pred/predictions.csv")).unwrap().lines().count();
    assert_eq!(csv(&two), csv(&one));
    assert!(!results[1].1.contains("eve epoch"), "rank 1 prints nothing of rank 0's:\n{}", results[1].1);
    assert!(results[0].1.contains("eve epoch 2/2"));
    let _ = std::fs::remove_dir_all(&dir);
}

/// The local addresses of the connected TCP sockets `pid` holds (IPv4 and IPv6), from
/// /proc. Listening sockets are left out: c10d's TCPStore listens on every interface, as
/// torch.distributed's does.
fn socket_addresses(pid: u32) -> Vec<String> {
    let inodes: Vec<String> = std::fs::read_dir(format!("/proc/{pid}/fd"))
        .map(|d| d.flatten().filter_map(|e| std::fs::read_link(e.path()).ok()).collect::<Vec<_>>())
        .unwrap_or_default()
        .iter()
        .filter_map(|l| l.to_str()?.strip_prefix("socket:[")?.strip_suffix(']').map(String::from))
        .collect();
    let mut out = vec![];
    for table in ["tcp", "tcp6"] {
        let text = std::fs::read_to_string(format!("/proc/{pid}/net/{table}")).unwrap_or_default();
        for line in text.lines().skip(1) {
            let cols: Vec<&str> = line.split_whitespace().collect();
            const LISTEN: &str = "0A";
            if cols.len() > 9 && cols[3] != LISTEN && inodes.iter().any(|i| i == cols[9]) {
                out.push(cols[1].split(':').next().unwrap().to_string());
            }
        }
    }
    out
}

/// 127.0.0.1 as /proc/net/tcp writes it, or its IPv6-mapped form.
fn is_loopback_hex(addr: &str) -> bool {
    addr == "0100007F" || addr.ends_with("0100007F") && addr.len() == 32 || addr == "00000000000000000000000001000000"
}

#[test]
fn killing_one_rank_stops_the_other_and_the_resumed_run_replays_the_uninterrupted_one() {
    if skip_without_c10d() {
        return;
    }
    let dir = common::tmpdir("dist-kill");
    let data = common::synth(&dir, 200, 7);
    let out = dir.join("out");
    let epochs = 5;
    let mut args = vec!["train-eve".to_string()];
    args.extend(train_args(&data, &out, &[&format!("eve.epoch={epochs}"), "distributed.timeout_s=900"]));
    let mut ranks = launch(&common::bin(), &args, 2, &dir, "kill", &[]);
    let run = out.join("tiny");
    let deadline = Instant::now() + RUN_LIMIT;
    let mut addresses = vec![];
    while metrics_lines(&run).is_empty() {
        assert!(Instant::now() < deadline, "no epoch finished:\n{}", ranks.text());
        for c in &ranks.children {
            addresses.extend(socket_addresses(c.id()));
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    assert!(!addresses.is_empty(), "the ranks' sockets were seen");
    assert!(addresses.iter().all(|a| is_loopback_hex(a)), "every socket on the loopback address: {addresses:?}");
    ranks.children[1].kill().unwrap();
    // The collectives' timeout (distributed.timeout_s) is longer than this bound, so rank 0
    // passes only by noticing the dead peer, not by timing out.
    let survivor = ranks.wait_rank(0, RUN_LIMIT);
    let log = ranks.logs()[0].clone();
    assert!(!survivor.success(), "rank 0 must fail when rank 1 is gone:\n{log}");
    assert!(log.contains("rank 0 of 2") && log.contains("--resume"), "a clear message:\n{log}");
    let done = metrics_lines(&run).len();
    assert!(done >= 1 && done < epochs, "{done} epochs finished before the kill");
    drop(ranks);
    args.push("--resume".into());
    let results = launch(&common::bin(), &args, 2, &dir, "resume", &[]).wait(RUN_LIMIT);
    all_succeed(&results);
    let epochs_logged: Vec<i64> = metrics_lines(&run).iter().map(|l| l["epoch"].as_i64().unwrap()).collect();
    assert_eq!(epochs_logged, (1..=epochs as i64).collect::<Vec<_>>(), "each epoch once, resumed after {done}");
    // The resumed run replays the uninterrupted one exactly.
    let mut whole = vec!["train-eve".to_string()];
    whole.extend(train_args(&data, &dir.join("whole"), &[&format!("eve.epoch={epochs}"), "distributed.timeout_s=900"]));
    all_succeed(&launch(&common::bin(), &whole, 2, &dir, "whole", &[]).wait(RUN_LIMIT));
    let resumed = common::read(&run.join("eve/last.safetensors"));
    let uninterrupted = common::read(&dir.join("whole/tiny/eve/last.safetensors"));
    for (name, t) in &uninterrupted {
        assert!(t.equal(&resumed[name]), "{name}: the resumed run differs from the uninterrupted one");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_interrupt_on_one_rank_stops_every_rank_after_the_same_batch() {
    if skip_without_c10d() {
        return;
    }
    let dir = common::tmpdir("dist-interrupt");
    let data = common::synth(&dir, 200, 8);
    let out = dir.join("out");
    let mut args = vec!["train-eve".to_string()];
    args.extend(train_args(&data, &out, &["eve.epoch=20"]));
    let ranks = launch(&common::bin(), &args, 2, &dir, "interrupt", &[]);
    let deadline = Instant::now() + RUN_LIMIT;
    while metrics_lines(&out.join("tiny")).is_empty() {
        assert!(Instant::now() < deadline, "no epoch finished:\n{}", ranks.text());
        std::thread::sleep(Duration::from_millis(200));
    }
    // As Ctrl-C would, but on one rank only (a terminal sends it to all).
    let pid = ranks.children[1].id().to_string();
    assert!(Command::new("kill").args(["-INT", &pid]).status().unwrap().success());
    let results = ranks.wait(RUN_LIMIT);
    let stops: Vec<String> = results
        .iter()
        .enumerate()
        .map(|(r, (ok, log))| {
            assert!(!ok, "rank {r} reports the stop as an error");
            // "interrupted after batch b of epoch e: the eve stage has …"
            let from = log.find("interrupted after batch");
            let said = &log[from.unwrap_or_else(|| panic!("rank {r} says where it was interrupted:\n{log}"))..];
            said[..said.find(':').unwrap()].to_string()
        })
        .collect();
    assert_eq!(stops[0], stops[1], "both ranks stop after the same batch");
    assert!(results[0].1.contains("--resume"), "rank 0 says how to resume:\n{}", results[0].1);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A rank whose rendezvous never comes says once what it waits for and fails at
/// `distributed.timeout_s`, in words, with no C++ frames or c10d retry logs; a
/// `MASTER_ADDR` that does not exist fails at once.
#[test]
fn a_rank_without_rank_0_or_with_an_unknown_host_fails_cleanly_at_the_limit() {
    if skip_without_c10d() {
        return;
    }
    let dir = common::tmpdir("dist-alone");
    let data = common::synth(&dir, 24, 1);
    let join = |addr: &str, port: &str| {
        let start = Instant::now();
        let out = Command::new(common::bin())
            .arg("train-eve")
            .args(train_args(&data, &dir.join("runs"), &["experiment=alone", "distributed.timeout_s=3"]))
            .env("RANK", "1")
            .env("WORLD_SIZE", "2")
            .env("MASTER_ADDR", addr)
            .env("MASTER_PORT", port)
            .env_remove("TORCH_CPP_LOG_LEVEL")
            .output()
            .unwrap();
        (out.status.code(), String::from_utf8_lossy(&out.stderr).into_owned(), start.elapsed())
    };
    let (code, err, took) = join("127.0.0.1", &free_port().to_string());
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("waiting up to 3 s") && err.contains("nothing answered at 127.0.0.1"), "{err}");
    assert!(!err.contains("frame #") && !err.contains("[c10d]"), "{err}");
    assert!(took >= Duration::from_secs(3) && took < Duration::from_secs(30), "failed after {took:?}:\n{err}");
    let (code, err, _) = join("no.such.host.invalid", "29500");
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("MASTER_ADDR=no.such.host.invalid does not resolve") && !err.contains("[c10d]"), "{err}");
}
