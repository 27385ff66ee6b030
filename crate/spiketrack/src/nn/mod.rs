//! Dense layers on CHW float tensors (`ndarray::Array3<f32>`, shape `[C, H, W]`, standard layout).
//!
//! Each fast kernel has a plain reference twin under `#[cfg(test)]` and a property test that they agree.

pub mod activation;
pub mod conv;
pub mod gemm;
pub mod norm;
pub mod pool;
pub mod shape;
pub(crate) mod wide;
pub mod xcorr;

pub use activation::{qcfs, relu, relu6, softmax2};
pub use conv::Conv2d;
pub use norm::BatchNorm;
pub use pool::{avg_pool, max_pool, Pool};
pub use shape::{add, centre_crop};
pub use wide::host_simd;
pub use xcorr::xcorr_depthwise;
