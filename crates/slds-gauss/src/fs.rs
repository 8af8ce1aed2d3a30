//! Atomic file writes, shared by every crate of the workspace that writes
//! output files (`slds::io`, `slds_learn::persist`, `slds_figure::render`).
//!
//! It lives in this lowest crate only so that all of them can reach it
//! without a new dependency edge; it has nothing to do with Gaussians and
//! needs no dependency of its own. Each caller maps the `std::io::Error` into
//! its own typed error with the path.

use std::ffi::OsString;
use std::fs::OpenOptions;
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// Distinguishes the temporary files of the threads of one process.
static COUNTER: AtomicU64 = AtomicU64::new(0);

/// Writes `bytes` to `path` atomically: readers see the old file or the whole
/// new one, never a torn or missing file, also when several threads or
/// processes write the same path at once (the last rename wins).
///
/// The bytes go to a temporary file `.<name>.<pid>.<n>.tmp` in the same
/// directory, created with `create_new` (so no two writers share one), which
/// is written, synced (`fsync`) and renamed over `path`; on Unix the
/// directory is then synced too, so the rename survives a crash (an error of
/// that last sync, which some file systems do not support, is ignored: the
/// file is in place by then). On any error the temporary file is removed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> io::Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let name = path
        .file_name()
        .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "path has no file name"))?;
    let (tmp, mut file) = loop {
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let mut tmp_name = OsString::from(".");
        tmp_name.push(name);
        tmp_name.push(format!(".{}.{n}.tmp", std::process::id()));
        let tmp = dir.join(tmp_name);
        match OpenOptions::new().write(true).create_new(true).open(&tmp) {
            Ok(f) => break (tmp, f),
            // Left over by a crashed process with the same pid: try the next name.
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(e),
        }
    };
    let written = file
        .write_all(bytes)
        .and_then(|()| file.sync_all())
        .and_then(|()| {
            drop(file);
            std::fs::rename(&tmp, path)
        });
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    #[cfg(unix)]
    if let Ok(d) = std::fs::File::open(&dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_replaces_and_leaves_no_temporary_file() {
        let dir = std::env::temp_dir().join(format!("slds-gauss-fs-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("a.txt");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        let names: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, vec![OsString::from("a.txt")]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// Two threads write the same path at once, each write of one uniform
    /// byte value, while a third keeps reading it: every read sees one whole
    /// write (never a torn or missing file), and no temporary file is left.
    #[test]
    fn concurrent_writers_never_leave_a_torn_or_missing_file() {
        const LEN: usize = 64 * 1024;
        const WRITES: u8 = 40;
        let dir = std::env::temp_dir().join(format!("slds-gauss-fs-race-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("model.bin");
        write_atomic(&p, &[0u8; LEN]).unwrap();
        let done = std::sync::atomic::AtomicBool::new(false);
        let (written, reads) = std::thread::scope(|s| {
            let writers: Vec<_> = (0..2u8)
                .map(|w| {
                    let p = &p;
                    s.spawn(move || -> io::Result<()> {
                        for i in 0..WRITES {
                            write_atomic(p, &vec![1 + w * WRITES + i; LEN])?;
                        }
                        Ok(())
                    })
                })
                .collect();
            let reader = s.spawn(|| -> Result<usize, String> {
                let mut reads = 0usize;
                while !done.load(Ordering::Acquire) {
                    let b = std::fs::read(&p).map_err(|e| format!("missing file: {e}"))?;
                    if b.len() != LEN || b.iter().any(|&x| x != b[0]) {
                        return Err(format!("torn file: {} bytes", b.len()));
                    }
                    reads += 1;
                }
                Ok(reads)
            });
            // Join the writers before stopping the reader, even if one failed.
            let written: Vec<_> = writers.into_iter().map(|w| w.join().unwrap()).collect();
            done.store(true, Ordering::Release);
            (written, reader.join().unwrap())
        });
        for w in written {
            w.expect("every write succeeds");
        }
        let reads = reads.expect("every read sees one whole write");
        assert!(reads > 0);
        let b = std::fs::read(&p).unwrap();
        assert_eq!(b.len(), LEN);
        // The last write of one of the two writers.
        assert!(b[0] == WRITES || b[0] == 2 * WRITES, "last value {}", b[0]);
        assert!(b.iter().all(|&x| x == b[0]));
        let names: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, vec![OsString::from("model.bin")]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn missing_directory_is_an_error_and_no_file_name_too() {
        let p = std::env::temp_dir().join("slds-gauss-no-such-dir/x/y.txt");
        assert_eq!(
            write_atomic(&p, b"x").unwrap_err().kind(),
            io::ErrorKind::NotFound
        );
        assert_eq!(
            write_atomic(Path::new("/"), b"x").unwrap_err().kind(),
            io::ErrorKind::InvalidInput
        );
    }
}
