//! A frame's points as `[x, y, z, v]` rows and as tensors, shared by the readers, the
//! ego-motion maths and the networks' inputs.

/// Points as an `N×4` tensor.
pub fn points_to_tensor(points: &[[f32; 4]]) -> tch::Tensor {
    tch::Tensor::from_slice(&points.iter().flatten().copied().collect::<Vec<f32>>()).view([-1, 4])
}

/// A `…×4` tensor as points.
pub fn tensor_to_points(t: &tch::Tensor) -> Vec<[f32; 4]> {
    let flat = Vec::<f32>::try_from(t.to_kind(tch::Kind::Float).flatten(0, -1)).expect("float32 points");
    flat.chunks_exact(4).map(|c| [c[0], c[1], c[2], c[3]]).collect()
}
