//! Labelling networks: a FuseNet-style two-branch CNN (RGB + depth for
//! views, RGB + height for map crops), trained and run in Rust.
//!
//! - [`ops`]: NCHW tensors and the layers' forward and backward passes
//!   (im2col + GEMM convolutions in parallel row tiles, batch norm, ReLU,
//!   pooling, upsampling, dropout): the reference the NHWC passes are
//!   tested against, and the benchmark's baseline.
//! - [`nhwc`]: the kernels on NHWC activations that inference and
//!   training run (direct and Winograd convolution with batch norm and
//!   ReLU fused, the weight gradient, batch norm on batch statistics and
//!   the backward passes of pooling and upsampling), the same bits on
//!   every CPU and at any thread count.
//! - [`model`]: the architecture ([`ArchConfig`]), parameters, inference,
//!   training pass, and the receptive field computed from the layers.
//! - [`loss`], [`optim`]: cross-entropy (ignores 255), Adam with decay.
//! - [`data`]: dataset samples, normalisation, augmentation, the
//!   background loader and which sample each batch slot draws
//!   (shuffled epochs, optionally hard-example sampling).
//! - [`train`]: `viewmap train` (validation, checkpoints, exact resume).
//! - [`evaluate`]: `viewmap evaluate` (confusion, IoU, precision, recall
//!   of a model on a dataset split; training validates and tests with it,
//!   and scores samples for hard-example sampling).
//! - [`calibrate`]: `viewmap calibrate` (per-class offsets on the
//!   classifier bias fitted to validation mIoU, undoing the tilt of
//!   class-weighted training).
//! - [`infer`]: probabilities of views (batched) and maps (one pass, the
//!   exact tiled method, the seed's sliding window).
//! - [`label`]: `viewmap label` of a folder's views and height map.
//! - [`file`](mod@file): the model file ([`Model`]: network, task, input
//!   normalisation, training record, metrics); [`record`]: the records it
//!   carries (its schema), which train / calibrate / evaluate fill in.
//!
//! Inside, the stack is one way (tests/layering.rs checks it): ops -> nhwc /
//! loss / optim -> model -> record -> file -> infer -> data -> evaluate -> label /
//! calibrate -> train.
//!
//! Why not burn: the design proposed burn 0.22 with its `flex` CPU backend,
//! measured here at ~20 GFLOP/s (12 s per training step of the reference
//! network, 0.34 s per 240x320 inference). These hand-written layers on
//! the `gemm` crate's kernels do the same work several times faster on the
//! same CPU (docs/performance.md has the figures), and build in seconds.

pub mod calibrate;
pub mod data;
pub mod evaluate;
pub mod file;
pub mod infer;
pub mod label;
pub mod loss;
pub mod model;
pub mod nhwc;
pub mod ops;
pub mod optim;
pub mod record;
pub mod train;

pub use file::{Model, Task};
pub use model::{ArchConfig, Network};
