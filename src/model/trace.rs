//! Optional capture of every module's outputs during a forward pass, named as the golden
//! files name them: `inter.<module>.<i>#<call>`.

use std::collections::HashMap;
use tch::Tensor;

#[derive(Debug, Default)]
pub struct Trace {
    enabled: bool,
    calls: HashMap<String, usize>,
    pub tensors: Vec<(String, Tensor)>,
}

impl Trace {
    pub fn off() -> Self {
        Trace::default()
    }

    pub fn on() -> Self {
        Trace { enabled: true, ..Trace::default() }
    }

    /// Whether this trace records (the attention maps are then computed).
    pub fn is_on(&self) -> bool {
        self.enabled
    }

    /// An attention block's features and map; the map exists wherever the trace is on
    /// (`Mode::maps` follows `is_on`).
    pub fn record_attended(&mut self, module: &str, feats: &Tensor, map: Option<&Tensor>) {
        if self.enabled {
            let map = map.expect("a recording trace asks for the attention maps");
            self.record(module, &[feats, map]);
        }
    }

    pub fn record(&mut self, module: &str, outputs: &[&Tensor]) {
        if !self.enabled {
            return;
        }
        let call = self.calls.entry(module.to_string()).or_insert(0);
        for (i, t) in outputs.iter().enumerate() {
            self.tensors.push((format!("inter.{module}.{i}#{call}"), t.detach().shallow_clone()));
        }
        *call += 1;
    }
}
