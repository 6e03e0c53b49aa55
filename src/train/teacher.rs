//! The mean teacher (Tarvainen & Valpola, NeurIPS 2017) of a MOS stage: a copy of the
//! model whose weights follow the student's as an exponential moving average, and whose
//! predictions, without dropout and from BatchNorm's running statistics, the student is
//! asked to agree with on every sampled point. Points without a label (a pseudo-label
//! left unknown) get no cross entropy; this is the one term that trains on them, towards
//! what a smoothed version of the model itself says.

use crate::model::{Model, Trace};
use anyhow::Result;
use tch::{Kind, Tensor};

pub struct Teacher {
    pub model: Model,
    /// The teacher's share of its own weights at each step (`train.teacher_decay`).
    decay: f64,
    /// The consistency term's weight in the loss (`train.consistency_weight`).
    pub weight: f64,
}

impl Teacher {
    /// A teacher equal to `student` (its weights and buffers), built as `fresh` is.
    pub fn new(mut fresh: Model, student: &Model, decay: f64, weight: f64) -> Result<Teacher> {
        fresh.vs.copy(&student.vs)?;
        fresh.vs.freeze();
        Ok(Teacher { model: fresh, decay, weight })
    }

    /// One step of the average: every floating-point variable (weights and BatchNorm's
    /// statistics) moves (1 − decay) of the way to the student's, in place; an integer
    /// buffer (BatchNorm's batch count) takes the student's.
    pub fn update(&self, student: &Model) {
        let own = self.model.vs.variables();
        tch::no_grad(|| {
            for (name, s) in student.vs.variables() {
                let mut t = own.get(&name).expect("the teacher is built as the student").shallow_clone();
                if s.is_floating_point() {
                    let _ = t.lerp_(&s, 1.0 - self.decay);
                } else {
                    t.copy_(&s);
                }
            }
        });
    }

    /// The mean squared difference of the moving probabilities of the student's logits
    /// (B × N × 2, trained) and the teacher's on the same pair.
    pub fn consistency(&self, student_logits: &Tensor, x1: &Tensor, x2: &Tensor) -> Tensor {
        let target = tch::no_grad(|| {
            let out = self.model.forward(x1, x2, false, &mut Trace::off());
            out.softmax(-1, Kind::Float).select(-1, 1)
        });
        let p = student_logits.softmax(-1, Kind::Float).select(-1, 1);
        (p - target).square().mean(Kind::Float)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::task::Task;
    use tch::Device;

    /// A small MOS model that samples from the first point, so that two passes over the same
    /// input sample alike (in training the random start is part of the teacher's noise).
    fn model() -> Model {
        let overrides = ["num_point=64", "model.transformer_dim=32", "model.fps_start=first"].map(String::from);
        let cfg = Config::load(None, &overrides).unwrap();
        Model::new(Task::Mos, &cfg.net(), Device::Cpu)
    }

    #[test]
    fn the_teacher_starts_as_the_student_and_moves_a_decays_share_towards_it() {
        let student = model();
        tch::manual_seed(5);
        let teacher = Teacher::new(model(), &student, 0.9, 1.0).unwrap();
        // A pass before the update, so that the frozen teacher's cached products exist.
        let x = Tensor::randn([2, 64, 4], (Kind::Float, Device::Cpu)) * 5.0;
        let _ = teacher.model.forward(&x, &x.flip([1]), false, &mut Trace::off());
        let (s, t) = (student.vs.variables(), teacher.model.vs.variables());
        assert!(s.iter().all(|(k, v)| v.equal(&t[k])), "a fresh teacher differs from its student");
        let before: Vec<(String, Tensor)> = t.iter().map(|(k, v)| (k.clone(), v.copy())).collect();
        tch::no_grad(|| {
            for v in s.values().filter(|v| v.is_floating_point()) {
                v.shallow_clone().copy_(&(v + 1.0));
            }
        });
        teacher.update(&student);
        for (k, old) in before {
            let now = &t[&k];
            if now.is_floating_point() {
                let moved = (now - &old - 0.1).abs().max().double_value(&[]);
                assert!(moved < 1e-5, "{k}: moved {moved} off 0.1 of the way");
            } else {
                assert!(now.equal(&s[&k]), "{k}: an integer buffer is the student's");
            }
        }
        // The teacher predicts from its new weights, not from products cached before the
        // update: as a model that was never frozen, given the same weights, does.
        let mut plain = model();
        plain.vs.copy(&teacher.model.vs).unwrap();
        let pass = |m: &Model| tch::no_grad(|| m.forward(&x, &x.flip([1]), false, &mut Trace::off()));
        let gap = (pass(&teacher.model) - pass(&plain)).abs().max().double_value(&[]);
        assert!(gap < 1e-4, "the updated teacher predicts {gap} off its weights");
    }

    #[test]
    fn consistency_is_zero_where_student_and_teacher_agree_and_trains_the_student() {
        let student = model();
        let teacher = Teacher::new(model(), &student, 0.99, 1.0).unwrap();
        let x1 = Tensor::randn([2, 64, 4], (Kind::Float, Device::Cpu)) * 5.0;
        let x2 = Tensor::randn([2, 64, 4], (Kind::Float, Device::Cpu)) * 5.0;
        let same = tch::no_grad(|| student.forward(&x1, &x2, false, &mut Trace::off()));
        let c = teacher.consistency(&same, &x1, &x2).double_value(&[]);
        assert!(c < 1e-12, "{c}");
        let logits = (same + Tensor::randn([2, 64, 2], (Kind::Float, Device::Cpu))).set_requires_grad(true);
        let loss = teacher.consistency(&logits, &x1, &x2);
        assert!(loss.double_value(&[]) > 1e-4);
        loss.backward();
        assert!(logits.grad().abs().sum(Kind::Float).double_value(&[]) > 0.0);
    }
}
