//! Where the time of a profiled benchmark goes: libtorch's Chrome trace summarised by each
//! op's self time (its duration less that of the ops it called), grouped into the matrix
//! products, the rest of libtorch's ops and the time outside any op (our Rust code: the
//! `rust` neighbour search, sampling, glue). An op call is one event of the trace, nested
//! calls included, as the profiler records them.

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

/// Ops whose self time is a matrix-product kernel (oneDNN or BLAS underneath; for int8,
/// FBGEMM's, whose self time includes quantizing the input).
const PRODUCTS: [&str; 10] = [
    "quantized::linear_dynamic",
    "quantized::linear_relu_dynamic",
    "aten::mm",
    "aten::addmm",
    "aten::bmm",
    "aten::baddbmm",
    "aten::_addmm_activation",
    "aten::mkldnn_linear",
    "aten::_mkldnn_linear",
    "aten::mkldnn_matmul",
];

/// One benchmark's profile in numbers (times in ms).
#[derive(Debug, Clone, Serialize)]
pub struct TraceSummary {
    /// From the first op's start to the last one's end.
    pub span_ms: f64,
    pub products_ms: f64,
    pub outside_ms: f64,
    pub op_calls: usize,
    pub copy_calls: usize,
    /// Calls and self time per op name (in the summary file, not the JSON rows).
    #[serde(skip)]
    pub per_op: BTreeMap<String, (usize, f64)>,
}

#[derive(Deserialize)]
struct Event {
    #[serde(default)]
    ph: String,
    #[serde(default)]
    name: String,
    #[serde(default)]
    ts: f64,
    #[serde(default)]
    dur: f64,
    #[serde(default)]
    tid: serde_json::Value,
}

/// A Chrome trace is either a bare list of events or an object holding them.
#[derive(Deserialize)]
#[serde(untagged)]
enum TraceFile {
    Events(Vec<Event>),
    Object {
        #[serde(rename = "traceEvents")]
        events: Vec<Event>,
    },
}

impl TraceSummary {
    pub fn read(path: &Path) -> Result<TraceSummary> {
        let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let file: TraceFile =
            serde_json::from_str(&text).with_context(|| format!("{}: not a Chrome trace", path.display()))?;
        let events = match file {
            TraceFile::Events(e) | TraceFile::Object { events: e } => e,
        };
        Ok(Self::of(events.into_iter().filter(|e| e.ph == "X").collect()))
    }

    fn of(events: Vec<Event>) -> TraceSummary {
        let mut by_thread: HashMap<String, Vec<Event>> = HashMap::new();
        for e in events {
            by_thread.entry(e.tid.to_string()).or_default().push(e);
        }
        let mut per_op: BTreeMap<String, (usize, f64)> = BTreeMap::new();
        let (mut covered, mut start, mut end, mut op_calls) = (0.0, f64::INFINITY, 0.0f64, 0);
        for mut evs in by_thread.into_values() {
            // Parents before children: earlier start first, longer first at the same start.
            evs.sort_by(|a, b| a.ts.total_cmp(&b.ts).then(b.dur.total_cmp(&a.dur)));
            // The open calls: (end, name, duration, their children's time).
            let mut open: Vec<(f64, &str, f64, f64)> = Vec::new();
            // Each call is closed once: its count and self time are taken then.
            let mut close = |(_, name, dur, children): (f64, &str, f64, f64)| {
                let op = per_op.entry(name.to_string()).or_default();
                op.0 += 1;
                op.1 += dur - children;
            };
            for e in &evs {
                while open.last().is_some_and(|o| o.0 <= e.ts) {
                    close(open.pop().unwrap());
                }
                match open.last_mut() {
                    Some(parent) => parent.3 += e.dur,
                    None => covered += e.dur,
                }
                op_calls += 1;
                open.push((e.ts + e.dur, &e.name, e.dur, 0.0));
                (start, end) = (start.min(e.ts), end.max(e.ts + e.dur));
            }
            open.into_iter().rev().for_each(&mut close);
        }
        let span = if op_calls == 0 { 0.0 } else { end - start };
        let products = PRODUCTS.iter().filter_map(|p| per_op.get(*p)).map(|(_, t)| t).sum::<f64>();
        let ms = |us: f64| us / 1e3;
        TraceSummary {
            span_ms: ms(span),
            products_ms: ms(products),
            outside_ms: ms(span - covered),
            op_calls,
            copy_calls: per_op.get("aten::copy_").map_or(0, |c| c.0),
            per_op: per_op.into_iter().map(|(n, (c, t))| (n, (c, ms(t)))).collect(),
        }
    }

    /// How many times its matrix products' time the profiled call took; none where it ran
    /// no product (the neighbour-search and loader rows).
    pub fn products_ratio(&self) -> Option<f64> {
        (self.products_ms > 0.0).then(|| self.span_ms / self.products_ms)
    }

    /// The parts and the `top` ops by self time, as Markdown.
    pub fn markdown(&self, title: &str, top: usize) -> String {
        let pct = |t: f64| format!("{:.1} %", 100.0 * t / self.span_ms);
        let ops: f64 = self.per_op.values().map(|(_, t)| t).sum();
        let names: Vec<&str> = PRODUCTS
            .iter()
            .filter(|p| self.per_op.contains_key(**p))
            .map(|p| p.rsplit("::").next().unwrap_or(p))
            .collect();
        let ratio = self.products_ratio().map_or(String::new(), |r| format!(", {r:.2}× the matrix products' time"));
        let mut out = format!(
            "{title}: {:.1} ms from the first op to the last, {} op calls ({} `copy_`){ratio}\n\n",
            self.span_ms, self.op_calls, self.copy_calls
        );
        out += "| part | time | share |\n|---|---|---|\n";
        out += &format!(
            "| matrix products ({}) | {:.1} ms | {} |\n",
            names.join(", "),
            self.products_ms,
            pct(self.products_ms)
        );
        let rest = ops - self.products_ms;
        out += &format!("| other libtorch ops | {rest:.1} ms | {} |\n", pct(rest));
        out += &format!(
            "| outside any op (Rust: neighbour search, sampling, glue) | {:.1} ms | {} |\n",
            self.outside_ms,
            pct(self.outside_ms)
        );
        out += "\n| op (self time) | calls | time | share |\n|---|---|---|---|\n";
        let mut by_time: Vec<_> = self.per_op.iter().collect();
        by_time.sort_by(|a, b| b.1 .1.total_cmp(&a.1 .1));
        for (name, (calls, t)) in by_time.into_iter().take(top) {
            out += &format!("| {name} | {calls} | {t:.1} ms | {} |\n", pct(*t));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn event(name: &str, tid: u32, ts: f64, dur: f64) -> Event {
        Event { ph: "X".into(), name: name.into(), ts, dur, tid: tid.into() }
    }

    #[test]
    fn self_times_subtract_children_and_threads_are_apart() {
        // linear [0, 100) calls addmm [10, 80), which calls copy_ [20, 30); a second
        // thread's op is no child of the first's; [100, 120) is outside any op.
        let s = TraceSummary::of(vec![
            event("aten::addmm", 1, 10.0, 70.0),
            event("aten::linear", 1, 0.0, 100.0),
            event("aten::copy_", 1, 20.0, 10.0),
            event("aten::relu_", 1, 120.0, 30.0),
            event("aten::mul", 2, 150.0, 10.0),
        ]);
        assert_eq!(s.op_calls, 5);
        assert_eq!(s.copy_calls, 1);
        assert_eq!(s.per_op["aten::linear"], (1, 0.030));
        assert_eq!(s.per_op["aten::addmm"], (1, 0.060));
        assert_eq!(s.per_op["aten::copy_"], (1, 0.010));
        assert_eq!(s.products_ms, 0.060);
        assert_eq!(s.span_ms, 0.160);
        assert!((s.outside_ms - 0.020).abs() < 1e-12);
        assert!((s.products_ratio().unwrap() - 0.160 / 0.060).abs() < 1e-12);
        let none = TraceSummary::of(vec![event("aten::sort", 1, 0.0, 5.0)]);
        assert_eq!(none.products_ratio(), None, "no product, no ratio");
        assert!(!none.markdown("t", 5).contains('×'));
        let md = s.markdown("t", 2);
        assert!(md.contains("2.67× the matrix products' time"), "{md}");
        assert!(md.contains("5 op calls (1 `copy_`)"), "{md}");
        assert!(md.contains("| aten::addmm | 1 | 0.1 ms |"), "{md}");
        assert!(!md.contains("aten::mul"), "only the top 2 ops: {md}");
    }
}
