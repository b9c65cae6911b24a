//! Results in, bytes out: the files a job writes and the folder they go to.

pub mod folder;
pub mod plot;
pub mod report;
