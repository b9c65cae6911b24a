//! Why a GPU run failed or could not start.

/// Why the GPU could not be used.
#[derive(Debug, Clone, thiserror::Error)]
pub enum GpuError {
    #[error("no GPU adapter found{0}")]
    NoAdapter(String),
    #[error("could not open the GPU device: {0}")]
    Device(String),
    /// A job the kernels cannot take (mixed structures, too many limits).
    #[error("{0}")]
    Job(String),
    #[error("GPU validation error {during}: {message}")]
    Validation { during: String, message: String },
    #[error("GPU poll failed: {0}")]
    Poll(String),
    #[error("read-back failed: {0}")]
    ReadBack(String),
    /// The device was lost (the driver's reason and message).
    #[error("{0}")]
    Lost(String),
    #[error("the pipeline cache is poisoned (a thread panicked building it)")]
    Poisoned,
}

/// A validation error caught in an error scope, while doing `during`.
pub fn validation(during: impl Into<String>, e: wgpu::Error) -> GpuError {
    GpuError::Validation { during: during.into(), message: e.to_string() }
}
