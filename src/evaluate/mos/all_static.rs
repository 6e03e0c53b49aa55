//! The trivial row: no point of any frame is moving. Not a method anyone would deploy, but
//! the floor that shows what the per-frame IoU rewards: a frame without movers scores a
//! moving IoU of 1 when nothing is labelled moving (the reference's rule), so on a split
//! where many frames have none, labelling nothing scores well on the per-frame mean
//! while its moving recall is 0. The IoU over the whole split (confusion) gives it 0 for
//! the moving class.

use crate::evaluate::context::{Context, MosData};
use crate::evaluate::method::{MethodId, MosMethod, MosRows, Scored};
use anyhow::Result;

pub struct AllStatic;

impl MosMethod for AllStatic {
    fn run(&self, cx: &Context, m: &MosData, _notes: &mut Vec<String>) -> Result<Option<MosRows>> {
        let rows = m.samples.get(cx.s).iter().map(|x| (x.frame, vec![0; x.seg.len()], x.seg.clone())).collect();
        Ok(Some(MosRows { id: MethodId::AllStatic, name: "no point moving".into(), rows, scored: Scored::Sampled }))
    }
}

#[cfg(test)]
mod tests {
    use crate::metrics::MosMetrics;

    #[test]
    fn labelling_nothing_moving_scores_on_frames_without_movers_and_not_on_the_split() {
        // Three frames without movers and one with: the per-frame mean rewards the empty
        // labelling, the split's confusion does not.
        let (none, some) = (vec![0, 0, 0], vec![0, 1, 1]);
        let labels = [&none, &none, &none, &some];
        let m = MosMetrics::of_frames(labels.iter().map(|t| (&[0, 0, 0][..], t.as_slice())));
        assert_eq!(m.iou_per_frame.moving, 0.75, "1 on each frame without movers, 0 on the one with");
        assert_eq!(m.iou_confusion.moving, 0.0);
        assert_eq!(m.accuracy.moving, 0.0, "its moving recall");
    }
}
