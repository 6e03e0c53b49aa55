//! The live view (`radarmoseve view`) against an independent client: Python's `websockets`
//! speaking Foxglove's WebSocket protocol from its published spec, with a protobuf decoder
//! for Foxglove's schemas (tests/live/foxglove_client.py). On loopback only, every run
//! bounded in frames and time.

mod common;

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const CLIENT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/live/foxglove_client.py");

fn python_ready() -> bool {
    common::python_with("websockets, google.protobuf")
}

fn python() -> PathBuf {
    radarmoseve::python::Python::find().program
}

/// A running view and the address it printed.
struct View {
    child: Child,
    url: String,
}

impl View {
    fn start(run: &Path, data: &Path, extra: &[&str]) -> View {
        let mut child = Command::new(common::bin())
            .args(["view", "--run"])
            .arg(run)
            .arg("--data")
            .arg(data)
            .args(["--listen", "127.0.0.1:0"])
            .args(extra)
            .stdout(Stdio::piped())
            // Never read here: a pipe nobody reads would block the view once full.
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap();
        let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
        let first = lines.next().expect("the view printed nothing").unwrap();
        let url = first.split_whitespace().find(|w| w.starts_with("ws://")).expect(&first).to_string();
        // The rest of stdout drains in a detached thread, so the view never blocks on it.
        std::thread::spawn(move || lines.map_while(Result::ok).for_each(drop));
        View { child, url }
    }

    /// Waits for the view to end by itself (at most `limit`), and its exit status.
    fn wait(mut self, limit: Duration) -> std::process::ExitStatus {
        let t0 = Instant::now();
        loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                return s;
            }
            if t0.elapsed() > limit {
                let _ = self.child.kill();
                panic!("the view did not end within {limit:?}");
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Ctrl-C, as a user at the terminal.
    fn interrupt(self, limit: Duration) -> std::process::ExitStatus {
        // SAFETY: kill(2) on the pid of our own child process, which has not been reaped.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGINT) };
        self.wait(limit)
    }
}

fn client(args: &[&str]) -> Child {
    Command::new(python()).arg("-W").arg("ignore").arg(CLIENT).args(args).stderr(Stdio::piped()).spawn().unwrap()
}

fn finish(c: Child, what: &str) {
    let out = c.wait_with_output().unwrap();
    assert!(out.status.success(), "{what}: {}", String::from_utf8_lossy(&out.stderr));
}

/// The decoded messages of a `decode` client's output, by topic.
fn decoded(path: &Path) -> BTreeMap<String, Vec<serde_json::Value>> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut by_topic: BTreeMap<String, Vec<serde_json::Value>> = BTreeMap::new();
    for line in text.lines().skip(1) {
        let m: serde_json::Value = serde_json::from_str(line).unwrap();
        by_topic.entry(m["topic"].as_str().unwrap().to_string()).or_default().push(m["value"].clone());
    }
    by_topic
}

#[test]
fn a_client_decodes_every_frame_as_infer_writes_it() {
    if !python_ready() {
        return;
    }
    let dir = common::tmpdir("live-decode");
    common::make_run(&dir.join("run"));
    let data = common::synth(&dir, 40, 2);
    let infer = Command::new(common::bin())
        .args(["infer", "--run"])
        .arg(dir.join("run"))
        .arg("--data")
        .arg(&data)
        .arg("--out")
        .arg(dir.join("pred"))
        .output()
        .unwrap();
    assert!(infer.status.success(), "{}", String::from_utf8_lossy(&infer.stderr));
    let view = View::start(&dir.join("run"), &data, &["--rate", "0", "--wait-clients", "1"]);
    let out = dir.join("decoded.jsonl");
    finish(client(&["decode", &view.url, "40", out.to_str().unwrap()]), "decode");
    assert!(view.wait(Duration::from_secs(120)).success());

    let header: serde_json::Value =
        serde_json::from_str(std::fs::read_to_string(&out).unwrap().lines().next().unwrap()).unwrap();
    assert_eq!(header["channels"]["/radarmoseve/points"], "foxglove.PointCloud");
    assert_eq!(header["channels"]["/radarmoseve/objects"], "foxglove.SceneUpdate");
    let m = decoded(&out);
    let status = &m["/radarmoseve/status"];
    // Every frame has a status, in order, predicted or not (frames 0–19 lack t − 20).
    assert_eq!(
        status.iter().map(|s| s["published"].as_u64().unwrap()).collect::<Vec<_>>(),
        (1..=40).collect::<Vec<_>>()
    );
    assert!(status[0]["state"].as_str().unwrap().contains("no history"));
    assert_eq!(status[39]["state"], "ok");
    let (ego, points) = (&m["/radarmoseve/ego_velocity"], &m["/radarmoseve/points"]);
    assert_eq!((ego.len(), points.len(), m["/radarmoseve/objects"].len()), (20, 20, 20));

    // The same frames as infer's table and files: speed, σ, every point and its probability.
    let summary = std::fs::read_to_string(dir.join("pred/summary.csv")).unwrap();
    let rows: Vec<Vec<&str>> = summary.lines().skip(1).map(|l| l.split(',').collect()).collect();
    for (e, p) in ego.iter().zip(points) {
        let n = e["frame"].as_u64().unwrap() as usize;
        let row = &rows[n];
        assert_eq!(format!("{:.4}", e["speed"].as_f64().unwrap()), row[3], "frame {n}'s speed");
        let sigma = e["sigma"].as_f64().map_or(String::new(), |s| format!("{s:.4}"));
        assert_eq!(sigma, row[4], "frame {n}'s σ");
        let file = std::fs::read_to_string(dir.join(format!("pred/frames/{n:06}.txt"))).unwrap();
        let lines: Vec<&str> = file.lines().skip(1).collect();
        let pts = p["points"].as_array().unwrap();
        assert_eq!(pts.len(), lines.len(), "frame {n}'s points");
        for (pt, line) in pts.iter().zip(lines) {
            let f = |k: &str| format!("{:.4}", pt[k].as_f64().unwrap());
            let moving = pt["moving"].as_u64().unwrap().to_string();
            let ours = [f("x"), f("y"), f("z"), f("doppler"), f("moving_prob"), moving];
            assert_eq!(ours.join(" "), line, "frame {n}");
        }
        let moving = pts.iter().filter(|p| p["moving"] == 1).count();
        assert_eq!(moving, e["moving_points"].as_u64().unwrap() as usize);
    }
}

#[test]
fn twenty_clients_at_once_a_stalled_one_loses_frames_and_no_other_does() {
    if !python_ready() {
        return;
    }
    let dir = common::tmpdir("live-faults");
    common::make_run(&dir.join("run"));
    let data = common::synth(&dir, 300, 3);
    const DECODERS: usize = 16;
    // Subscribers: the decoders, the stalled client's two connections, the one that hangs up.
    let watchers = (DECODERS + 3).to_string();
    let view = View::start(&dir.join("run"), &data, &["--rate", "0", "--loop", "--wait-clients", &watchers]);
    let out = |name: &str| dir.join(name).to_str().unwrap().to_string();
    // The stalled client reads nothing for 1,500 frames: more than its queue, the
    // server's socket buffer (4 MiB at most on Linux) and its own hold.
    let stall = client(&["stall", &view.url, "1500", &out("stall.json")]);
    let hangup = client(&["hangup", &view.url]);
    let decoders: Vec<Child> =
        (0..DECODERS).map(|i| client(&["decode", &view.url, "600", &out(&format!("d{i}.jsonl"))])).collect();
    // Garbage connects once the others are subscribed: its connections do not subscribe.
    std::thread::sleep(Duration::from_millis(500));
    let garbage = client(&["garbage", &view.url]);
    for (i, d) in decoders.into_iter().enumerate() {
        finish(d, &format!("decoder {i}"));
    }
    finish(hangup, "hangup");
    finish(garbage, "garbage");
    finish(stall, "stall");
    let status = view.interrupt(Duration::from_secs(60));
    assert!(status.success(), "Ctrl-C ends the view cleanly: {status:?}");

    // Every decoder got every frame of two passes, in order, and the same messages.
    let first = decoded(Path::new(&out("d0.jsonl")));
    let published: Vec<u64> = first["/radarmoseve/status"].iter().map(|s| s["published"].as_u64().unwrap()).collect();
    assert_eq!(published, (1..=600).collect::<Vec<_>>());
    for i in 1..DECODERS {
        let other = decoded(Path::new(&out(&format!("d{i}.jsonl"))));
        for topic in ["/radarmoseve/points", "/radarmoseve/ego_velocity", "/radarmoseve/objects"] {
            assert_eq!(other[topic], first[topic], "decoder {i}, {topic}");
        }
    }
    // The stalled client lost frames (gaps in `published`) and then caught up.
    let stall: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out("stall.json")).unwrap()).unwrap();
    let got: Vec<u64> = stall["published"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap()).collect();
    let last = *got.last().expect("the stalled client got nothing after it resumed");
    assert!(last >= 1500, "it resumed at {last}");
    let lost = last as usize - got.len();
    assert!(lost > 0, "a client that stops reading loses frames: it received all {last}");
    assert!(got.windows(2).all(|w| w[1] > w[0]), "frames arrive in order");
}

#[test]
fn a_port_in_use_or_a_bad_address_is_refused_before_any_work() {
    let dir = common::tmpdir("live-port");
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    // The run and the data do not exist: the address is checked first.
    let view = |listen: &str| {
        Command::new(common::bin())
            .args(["view", "--run"])
            .arg(dir.join("no-run"))
            .arg("--data")
            .arg(dir.join("no-data"))
            .args(["--listen", listen])
            .output()
            .unwrap()
    };
    for (listen, says) in [
        (format!("127.0.0.1:{port}"), "the port is in use"),
        ("nonsense".to_string(), "not an address"),
        ("127.0.0.1:99999".to_string(), "not an address"),
        ("192.0.2.1:8765".to_string(), "this machine has no address 192.0.2.1"),
    ] {
        let out = view(&listen);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{listen}");
        assert!(err.contains(says) && err.contains(&listen), "{listen}: {err}");
        assert!(!err.contains("no-run"), "{listen}: the address is refused before the run is read: {err}");
    }
    drop(taken);
}

#[test]
fn a_recording_holds_every_message_at_its_frame_s_stamp_and_is_never_overwritten() {
    if !common::python_with("mcap, google.protobuf") {
        return;
    }
    let dir = common::tmpdir("live-record");
    common::make_run(&dir.join("run"));
    let data = common::synth(&dir, 30, 4);
    let rec = dir.join("seen.mcap");
    let view = || {
        Command::new(common::bin())
            .args(["view", "--run"])
            .arg(dir.join("run"))
            .arg("--data")
            .arg(&data)
            .args(["--listen", "127.0.0.1:0", "--rate", "0", "--record"])
            .arg(&rec)
            .output()
            .unwrap()
    };
    let out = view();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // Read by Foxglove's own Python reader, the clouds decoded from the schema stored.
    let script = r#"
import sys, collections
from mcap.reader import make_reader
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
r = make_reader(open(sys.argv[1], "rb"))
count, stamps, points = collections.Counter(), [], []
for schema, channel, m in r.iter_messages():
    count[channel.topic] += 1
    if channel.topic.endswith("/status"):
        stamps.append(m.log_time)
    if schema.name == "foxglove.PointCloud":
        pool = descriptor_pool.DescriptorPool()
        for f in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
            pool.Add(f)
        cloud = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name)).FromString(m.data)
        points.append(len(cloud.data) // cloud.point_stride)
print(count["/radarmoseve/status"], count["/radarmoseve/points"], count["/radarmoseve/objects"], count["/radarmoseve/ego_velocity"])
print(" ".join(str(s) for s in stamps))
print(" ".join(str(p) for p in points))
"#;
    let read = Command::new(python()).args(["-c", script]).arg(&rec).output().unwrap();
    assert!(read.status.success(), "{}", String::from_utf8_lossy(&read.stderr));
    let text = String::from_utf8(read.stdout).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    // Frames 0–19 have no history: a status each, and the rest everything.
    assert_eq!(lines[0], "30 10 10 10");
    let stamps: Vec<u64> = lines[1].split(' ').map(|s| s.parse().unwrap()).collect();
    assert_eq!(stamps, (0..30).map(|n| n * 100_000_000).collect::<Vec<u64>>(), "each at its frame's stamp (10 Hz)");
    let frames = radarmoseve::data::source::read(
        radarmoseve::data::source::SourceFormat::Moseve,
        &data,
        &radarmoseve::data::source::ReadOptions::default(),
    )
    .unwrap()
    .frames;
    let expected: Vec<String> = frames[20..].iter().map(|f| f.points.len().to_string()).collect();
    assert_eq!(lines[2], expected.join(" "), "every point of every predicted frame");

    let before = std::fs::read(&rec).unwrap();
    let again = view();
    assert!(!again.status.success() && String::from_utf8_lossy(&again.stderr).contains("seen.mcap"));
    assert_eq!(std::fs::read(&rec).unwrap(), before, "an existing file is never overwritten");
}
