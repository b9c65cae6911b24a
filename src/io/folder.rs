//! The results folder: one run's, whole, or nothing.
//!
//! Files go into a hidden staging folder beside the target, which is
//! renamed into place by [`OutputDir::commit`] (and removed if the job
//! fails or is dropped uncommitted). While a job prepares a folder it
//! holds an exclusive lock on `.<name>.lock` beside it, so a second job
//! aimed at the same folder is refused at once (exit 2) instead of mixing
//! its files with the first one's. The lock goes with the process (a
//! killed run leaves the file, never a held lock), and the file is removed
//! when the job lets go.

use std::fs::File;
use std::path::{Path, PathBuf};

/// Whether `--force` may replace `target`: it does not exist, or it is an
/// empty folder or a results folder (one with a `manifest.json`). The
/// working directory or any other folder with files in it is not.
pub fn is_replaceable(target: &Path) -> bool {
    if !target.is_dir() {
        return true;
    }
    target.join("manifest.json").is_file() || std::fs::read_dir(target).is_ok_and(|mut d| d.next().is_none())
}

/// A results folder being written.
pub struct OutputDir {
    target: PathBuf,
    staging: PathBuf,
    force: bool,
    committed: bool,
    /// Keep the staging folder when dropped uncommitted (resumable runs).
    keep: bool,
    lock: Option<FolderLock>,
    /// The folder's files, in the order they were written (the staging
    /// files of a checkpoint are not among them): what the manifest lists.
    written: std::sync::Mutex<Vec<String>>,
}

/// An exclusive lock on a results folder's name, held until dropped.
struct FolderLock {
    path: PathBuf,
    file: File,
}

impl FolderLock {
    /// Take the lock of `target`, or say which folder is busy.
    fn take(target: &Path, parent: &Path, name: &str) -> Result<FolderLock, OutputError> {
        let path = parent.join(format!(".{name}.lock"));
        loop {
            let file = File::options()
                .create(true)
                .truncate(false)
                .write(true)
                .open(&path)
                .map_err(|e| OutputError::Io(path.clone(), e))?;
            match file.try_lock() {
                Ok(()) => {}
                Err(std::fs::TryLockError::WouldBlock) => return Err(OutputError::Busy(target.to_path_buf())),
                Err(std::fs::TryLockError::Error(e)) => return Err(OutputError::Io(path, e)),
            }
            // The holder before us removes the file as it lets go: a lock on
            // a file no longer at `path` guards nothing, so open it again.
            if same_file(&file, &path) {
                return Ok(FolderLock { path, file });
            }
        }
    }
}

/// Whether `path` still names the open `file`.
#[cfg(unix)]
fn same_file(file: &File, path: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (file.metadata(), std::fs::metadata(path)) {
        (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
        _ => false,
    }
}

/// Elsewhere the lock file is never removed, so it always names the file.
#[cfg(not(unix))]
fn same_file(_: &File, _: &Path) -> bool {
    true
}

impl Drop for FolderLock {
    fn drop(&mut self) {
        // Removed while still held, so that nobody can lock it in between
        // and believe it holds the folder (see `take`).
        #[cfg(unix)]
        let _ = std::fs::remove_file(&self.path);
        let _ = self.file.unlock();
    }
}

/// The results folder (with a `manifest.json`) that `target` would sit
/// inside, if any: a results folder inside another would be deleted
/// without a word when the outer one is replaced with `--force`.
fn enclosing_results(target: &Path) -> Option<PathBuf> {
    let abs = std::path::absolute(target).ok()?;
    abs.ancestors().skip(1).find(|a| a.join("manifest.json").is_file()).map(Path::to_path_buf)
}

/// The checks of a results folder `target` that need no lock, run before
/// any work: a file where the folder should be, an existing folder without
/// `force`, a folder `--force` may not replace, a folder inside another
/// results folder.
pub fn check_target(target: &Path, force: bool) -> Result<(), OutputError> {
    if target.is_file() {
        return Err(OutputError::NotAFolder(target.to_path_buf()));
    }
    if target.exists() && !force {
        return Err(OutputError::Exists(target.to_path_buf()));
    }
    // `--force` replaces a results folder, and nothing else: a folder
    // without a manifest (the working directory, a home) is refused.
    if force && !is_replaceable(target) {
        return Err(OutputError::NotResults(target.to_path_buf()));
    }
    if let Some(outer) = enclosing_results(target) {
        return Err(OutputError::Nested(target.to_path_buf(), outer));
    }
    Ok(())
}

/// Refuse a results folder `target` that is one of a job's `inputs` (a
/// folder it reads): writing it would replace what is being read.
pub fn check_not_input(target: &Path, inputs: &[&Path]) -> Result<(), OutputError> {
    let same = |a: &Path, b: &Path| match (a.canonicalize(), b.canonicalize()) {
        (Ok(x), Ok(y)) => x == y,
        _ => false,
    };
    match inputs.iter().find(|i| same(target, i)) {
        Some(_) => Err(OutputError::IsInput(target.to_path_buf())),
        None => Ok(()),
    }
}

impl OutputDir {
    /// The target's name and parent folder, after the checks that need no
    /// lock ([`check_target`]).
    fn locate(target: &Path, force: bool) -> Result<(String, PathBuf), OutputError> {
        check_target(target, force)?;
        let name = target.file_name().and_then(|s| s.to_str()).unwrap_or("results").to_string();
        let parent = match target.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        if parent.is_file() {
            return Err(OutputError::NotAFolder(parent));
        }
        std::fs::create_dir_all(&parent).map_err(|e| OutputError::Io(parent.clone(), e))?;
        Ok((name, parent))
    }

    fn new(target: &Path, staging: PathBuf, force: bool, keep: bool, lock: FolderLock) -> OutputDir {
        OutputDir {
            target: target.to_path_buf(),
            staging,
            force,
            committed: false,
            keep,
            lock: Some(lock),
            written: std::sync::Mutex::new(Vec::new()),
        }
    }

    /// Prepare to write `target`. An existing `target` is an error unless
    /// `force`, in which case it is replaced at commit.
    pub fn create(target: &Path, force: bool) -> Result<OutputDir, OutputError> {
        let (name, parent) = OutputDir::locate(target, force)?;
        let lock = FolderLock::take(target, &parent, &name)?;
        // Checked again under the lock: another job may have committed it.
        OutputDir::locate(target, force)?;
        let staging = parent.join(format!(".{name}.incomplete-{}", std::process::id()));
        if staging.exists() {
            let _ = std::fs::remove_dir_all(&staging);
        }
        std::fs::create_dir(&staging).map_err(|e| OutputError::Io(staging.clone(), e))?;
        Ok(OutputDir::new(target, staging, force, false, lock))
    }

    /// Like [`create`](OutputDir::create), with a staging folder whose name
    /// does not depend on the process (`.<name>.incomplete`), kept when the
    /// job fails or is interrupted so that `--resume` can continue it. With
    /// `resume` the existing staging folder is reused (an error if there is
    /// none); without it an old one is removed.
    pub fn resumable(target: &Path, force: bool, resume: bool) -> Result<OutputDir, OutputError> {
        let (name, parent) = OutputDir::locate(target, force)?;
        let lock = FolderLock::take(target, &parent, &name)?;
        OutputDir::locate(target, force)?;
        let staging = parent.join(format!(".{name}.incomplete"));
        if resume {
            if !staging.join("checkpoint.json").exists() {
                return Err(OutputError::NothingToResume(staging));
            }
        } else {
            if staging.exists() {
                std::fs::remove_dir_all(&staging).map_err(|e| OutputError::Io(staging.clone(), e))?;
            }
            std::fs::create_dir(&staging).map_err(|e| OutputError::Io(staging.clone(), e))?;
        }
        Ok(OutputDir::new(target, staging, force, true, lock))
    }

    /// Write a file atomically inside the staging folder (temporary name,
    /// then rename), for checkpoints.
    pub fn write_atomic(&self, name: &str, bytes: impl AsRef<[u8]>) -> Result<(), OutputError> {
        let tmp = self.staging.join(format!("{name}.tmp"));
        std::fs::write(&tmp, bytes).map_err(|e| OutputError::Io(tmp.clone(), e))?;
        let p = self.staging.join(name);
        std::fs::rename(&tmp, &p).map_err(|e| OutputError::Io(p, e))
    }

    /// Where files are being written.
    pub fn path(&self) -> &Path {
        &self.staging
    }

    /// The folder the files will be in.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Write one file into the staging folder.
    pub fn write(&self, name: &str, bytes: impl AsRef<[u8]>) -> Result<(), OutputError> {
        let p = self.staging.join(name);
        std::fs::write(&p, bytes).map_err(|e| OutputError::Io(p, e))?;
        self.adopt(name);
        Ok(())
    }

    /// `name` opened to append to (created if absent), and counted among
    /// the folder's files: a file streamed as the job runs.
    pub fn append(&self, name: &str) -> Result<File, OutputError> {
        let p = self.staging.join(name);
        let f = std::fs::OpenOptions::new().create(true).append(true).open(&p).map_err(|e| OutputError::Io(p, e))?;
        self.adopt(name);
        Ok(f)
    }

    /// The size of `name` in bytes.
    pub fn size(&self, name: &str) -> Result<u64, OutputError> {
        let p = self.staging.join(name);
        std::fs::metadata(&p).map(|m| m.len()).map_err(|e| OutputError::Io(p, e))
    }

    /// Cut `name` back to its first `len` bytes (a resumed run drops the
    /// rows written after its checkpoint).
    pub fn truncate(&self, name: &str, len: u64) -> Result<(), OutputError> {
        let p = self.staging.join(name);
        let f = std::fs::OpenOptions::new().write(true).open(&p).map_err(|e| OutputError::Io(p.clone(), e))?;
        f.set_len(len).map_err(|e| OutputError::Io(p, e))
    }

    /// Delete the staging file `name` (a superseded checkpoint's); one that
    /// is already gone is no error.
    pub fn remove(&self, name: &str) {
        let _ = std::fs::remove_file(self.staging.join(name));
        self.written.lock().unwrap_or_else(|e| e.into_inner()).retain(|n| n != name);
    }

    /// Count `name` among the folder's files (once).
    fn adopt(&self, name: &str) {
        let mut w = self.written.lock().unwrap_or_else(|e| e.into_inner());
        if !w.iter().any(|n| n == name) {
            w.push(name.to_string());
        }
    }

    /// The folder's files written so far, in the order written.
    pub fn written(&self) -> Vec<String> {
        self.written.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }

    /// The data files written so far (the CSVs), for a report's links.
    pub fn data_files(&self) -> Vec<String> {
        self.written().into_iter().filter(|n| n.ends_with(".csv")).collect()
    }

    /// The folder's files in the order written, then `last` (the manifest,
    /// which lists them and so is written after them).
    pub fn listing(&self, last: &str) -> Vec<String> {
        let mut w = self.written();
        w.retain(|n| n != last);
        w.push(last.to_string());
        w
    }

    /// Move the finished folder into place (still under the lock).
    pub fn commit(mut self) -> Result<PathBuf, OutputError> {
        if self.target.exists() {
            if !self.force {
                return Err(OutputError::Exists(self.target.clone()));
            }
            std::fs::remove_dir_all(&self.target).map_err(|e| OutputError::Io(self.target.clone(), e))?;
        }
        std::fs::rename(&self.staging, &self.target).map_err(|e| OutputError::Io(self.target.clone(), e))?;
        self.committed = true;
        self.lock.take();
        Ok(self.target.clone())
    }
}

impl Drop for OutputDir {
    fn drop(&mut self) {
        if !self.committed && !self.keep {
            let _ = std::fs::remove_dir_all(&self.staging);
        }
    }
}

/// Failures of the results folder.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    #[error("{0}: the results folder exists; pass --force to replace it, or --out to write elsewhere")]
    Exists(PathBuf),
    #[error("{0}: another eha-sweep job is writing this results folder; wait for it, or give --out another folder")]
    Busy(PathBuf),
    #[error("{0}: is a file, not a folder; give --out a folder path")]
    NotAFolder(PathBuf),
    #[error("{0}: exists, has files and is not an eha-sweep results folder (no manifest.json); --force replaces only results folders: give --out a new folder")]
    NotResults(PathBuf),
    #[error("{0}: is inside the results folder {1}, and replacing that study would delete it; give --out a folder outside it")]
    Nested(PathBuf, PathBuf),
    #[error("{0}: is one of the folders this command reads; give --out another folder")]
    IsInput(PathBuf),
    #[error("{0}: nothing to resume (no checkpoint); run without --resume")]
    NothingToResume(PathBuf),
    #[error("{0}: cannot write: {1}")]
    Io(PathBuf, #[source] std::io::Error),
}

impl OutputError {
    /// Whether the error is the user's to fix (exit 2) rather than the
    /// machine's.
    pub fn is_usage(&self) -> bool {
        !matches!(self, OutputError::Io(..))
    }
}
