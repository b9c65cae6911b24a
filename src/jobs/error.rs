//! The error of a job: every way a subcommand's work can stop, typed, so
//! that the binary's edge maps it to an exit status without guessing (2
//! for what the user must change: an input, a flag, a results folder in
//! the way; 1 for a run that failed).

use crate::engine::driver::RunError;
use crate::input::InputError;
use crate::io::folder::OutputError;

/// Why a job stopped.
#[derive(Debug, thiserror::Error)]
pub enum JobError {
    /// A file, a key or a flag that must change.
    #[error(transparent)]
    Input(#[from] InputError),
    /// The results folder: in the way, busy, or not writable.
    #[error(transparent)]
    Output(#[from] OutputError),
    /// The run on the backend.
    #[error(transparent)]
    Run(#[from] RunError),
    /// A figure that could not be drawn.
    #[error(transparent)]
    Figure(#[from] crate::io::plot::FigureError),
    /// A backend that failed on a chunk run outside the driver.
    #[error(transparent)]
    Backend(#[from] crate::engine::BackendError),
    /// Reading or writing a file outside the results folder's own writes.
    #[error(transparent)]
    Io(#[from] std::io::Error),
    /// A stage that failed and says why: a figure, the simulation, a
    /// variant a study cannot do without, a folder that disagrees with
    /// itself.
    #[error("{0}")]
    Failed(String),
}

impl JobError {
    /// The exit status: 2 for bad input (a file, a flag, a results folder
    /// that exists, is busy or is a file), 1 otherwise.
    pub fn exit_status(&self) -> u8 {
        match self {
            JobError::Input(_) => 2,
            JobError::Output(e) if e.is_usage() => 2,
            _ => 1,
        }
    }

    /// A failed stage's error from its message.
    pub fn failed(message: impl Into<String>) -> JobError {
        JobError::Failed(message.into())
    }
}

/// A job's result.
pub type Result<T, E = JobError> = std::result::Result<T, E>;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn input_and_usage_errors_exit_2_and_failures_1() {
        assert_eq!(JobError::from(InputError::flag("--samples", "0: too few")).exit_status(), 2);
        let exists = OutputError::Exists(std::path::PathBuf::from("out"));
        assert!(exists.is_usage());
        assert_eq!(JobError::from(exists).exit_status(), 2);
        let io = OutputError::Io(std::path::PathBuf::from("out"), std::io::Error::other("disk full"));
        assert_eq!(JobError::from(io).exit_status(), 1);
        assert_eq!(JobError::failed("the figure").exit_status(), 1);
        let run = RunError::Failed { lo: 0, hi: 8, why: "lost".into() };
        assert_eq!(JobError::from(run).exit_status(), 1);
    }
}
