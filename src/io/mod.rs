//! Results in, bytes out: the files a job writes and the folder they go to.
//! Every exporter is a pure function (plain structs in, text or bytes out);
//! only [`folder`] touches the file system.

pub mod compare;
pub mod figures;
pub mod folder;
pub mod manifest;
pub mod peers;
pub mod plot;
pub mod rare;
pub mod report;
pub mod sensitivity;
pub mod tables;
pub mod timeseries;
pub mod variants;
