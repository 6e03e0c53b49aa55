//! The RadarMOSEVE networks as libtorch tensors, with the reference's state_dict names.

mod attention;
mod eve_output;
pub mod fit_head;
pub mod layers;
mod networks;
mod trace;
mod transition;

pub use eve_output::{EgoEstimate, EveOutput};
pub use layers::{BatchNorm, BnSettings, Linear, Mode};
pub use networks::{level_channels, EveNet, Level, MosNet, Shared, Staged};
pub use trace::Trace;

use crate::config::{NetConfig, Precision};
use crate::neighbours::NeighbourSearch;
use crate::task::Task;
use tch::nn::VarStore;
use tch::{Device, Tensor};

#[derive(Debug)]
enum Net {
    Eve(Box<EveNet>),
    Mos(Box<MosNet>),
}

/// A network with its variables, ready to train, evaluate or save.
#[derive(Debug)]
pub struct Model {
    pub vs: VarStore,
    pub task: Task,
    pub shared: Shared,
    net: Net,
    dropout: f64,
    pub precision: Precision,
    /// Whether the attention uses the fused CPU kernel where it applies (`ops`).
    pub fused_attention: bool,
}

/// The first BatchNorm momentum of the schedule (PyTorch's default).
pub const BN_MOMENTUM_START: f64 = 0.1;

impl Model {
    /// Builds the network with PyTorch's default initialisation from the current torch seed.
    pub fn new(task: Task, net: &NetConfig, device: Device) -> Model {
        if net.precision == crate::config::Precision::Int8 && device != Device::Cpu {
            eprintln!("warning: precision int8 runs on the CPU only; on {device:?} the products stay float32");
        }
        let vs = VarStore::new(device);
        let shared = Shared {
            nb: NeighbourSearch::new(net.model.neighbours, net.model.fps_start),
            bn: BnSettings::new(BN_MOMENTUM_START),
        };
        let bn = &shared.bn;
        let layers = match task {
            Task::Eve => Net::Eve(Box::new(EveNet::new(&vs.root(), net, bn))),
            Task::Mos => Net::Mos(Box::new(MosNet::new(&vs.root(), net, bn))),
        };
        Model {
            vs,
            task,
            shared,
            net: layers,
            dropout: net.model.dropout,
            precision: net.precision,
            fused_attention: net.fused_attention,
        }
    }

    /// EVE: ego speed `B×1`; MOS: logits `B×N×2`. `x1` is the current frame, `x2` the
    /// previous one, both `B×N×4`.
    pub fn forward(&self, x1: &Tensor, x2: &Tensor, train: bool, trace: &mut Trace) -> Tensor {
        let mode = Mode { maps: trace.is_on(), ..self.mode(train) };
        let out = layers::with_precision(self.precision, || match &self.net {
            Net::Eve(n) => n.forward(x1, x2, &self.shared, mode, trace),
            Net::Mos(n) => n.forward(x1, x2, &self.shared, mode, trace),
        });
        // Losses and metrics always see float32.
        layers::full_precision(&out)
    }

    fn mode(&self, train: bool) -> Mode {
        Mode { train, dropout: self.dropout, fused: self.fused_attention, maps: false }
    }

    fn staged(&self) -> &dyn Staged {
        match &self.net {
            Net::Eve(n) => n.as_ref(),
            Net::Mos(n) => n.as_ref(),
        }
    }

    /// One frame's levels in eval mode: the per-frame half of `forward`, for streams.
    pub fn encode(&self, x: &Tensor) -> Vec<Level> {
        let mode = self.mode(false);
        layers::with_precision(self.precision, || self.staged().encode(x, &self.shared, mode))
    }

    /// The output for a frame's levels and the previous frame's, in eval mode: equal to
    /// `forward` on the two frames.
    pub fn decode(&self, current: &[Level], previous: Option<&[Level]>) -> Tensor {
        let mode = self.mode(false);
        let out =
            layers::with_precision(self.precision, || self.staged().decode(current, previous, &self.shared, mode));
        layers::full_precision(&out)
    }

    /// Whether the output depends on the previous frame at all.
    pub fn uses_previous(&self) -> bool {
        self.staged().uses_previous()
    }

    pub fn set_bn_momentum(&self, m: f64) {
        self.shared.bn.set(m)
    }

    /// Synchronised BatchNorm over `group`'s ranks in training (None: per rank).
    pub fn set_bn_sync(&self, group: Option<std::sync::Arc<crate::distributed::Group>>) {
        self.shared.bn.set_sync(group)
    }

    /// Why the last training pass could not synchronise its BatchNorm statistics, if so.
    pub fn take_sync_failure(&self) -> Option<String> {
        self.shared.bn.take_failure()
    }

    /// Sets the Doppler-fit head's σ calibration scale; false where the model has no σ
    /// (MOS, the paper's EVE head).
    pub fn set_sigma_scale(&self, scale: f64) -> bool {
        match &self.net {
            Net::Eve(n) => n.set_sigma_scale(scale),
            Net::Mos(_) => false,
        }
    }

    /// MOS's residual head's threshold logit of points with this margin `B×N×1`
    /// (`MosNet::threshold_logit`); none for EVE and the paper's MOS head.
    pub fn threshold_logit(&self, margin: &Tensor) -> Option<Tensor> {
        match &self.net {
            Net::Mos(n) => n.threshold_logit(margin),
            Net::Eve(_) => None,
        }
    }

    pub fn num_parameters(&self) -> i64 {
        self.vs.trainable_variables().iter().map(Tensor::numel).sum::<usize>() as i64
    }
}
