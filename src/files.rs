//! Every file the library opens goes through here, so that one rule holds for all of them
//! (checkpoints, the search log, TabPFN weights):
//!
//! * reading: a regular file only (a FIFO would block forever, a device never ends), of at
//!   most a stated size, checked before a parser sees a byte;
//! * writing: a regular file, or a new file in an existing directory; never a FIFO, device,
//!   socket or directory, and a rename never replaces one of those (run as root,
//!   `save_path=/dev/null` would otherwise replace the system's /dev/null);
//! * a path longer than the OS allows is the OS's ENAMETOOLONG, reported as an error: nothing
//!   here shortens a path.
//!
//! Each open uses O_NONBLOCK and checks the opened file again (fstat): a path that turns into
//! a FIFO between the check and the open returns at once instead of blocking, and is refused.

use crate::error::{check_regular_file, Error, Result};
use std::fs::{File, OpenOptions};
use std::io::Read;
use std::os::unix::fs::{FileTypeExt, OpenOptionsExt};
use std::path::Path;

/// What a file type is, in words (for messages); None for a regular file.
fn special_kind(t: std::fs::FileType) -> Option<&'static str> {
    if t.is_file() {
        None
    } else if t.is_dir() {
        Some("a directory")
    } else if t.is_fifo() {
        Some("a FIFO")
    } else if t.is_socket() {
        Some("a socket")
    } else if t.is_block_device() || t.is_char_device() {
        Some("a device")
    } else {
        Some("not a regular file")
    }
}

fn io(what: &str, path: &Path, e: std::io::Error) -> Error {
    Error::io(format!("{what} {}: {e}", path.display()))
}

/// After an open: the file must (still) be regular.
fn check_opened(f: &File, what: &str, path: &Path) -> Result<std::fs::Metadata> {
    let m = f.metadata().map_err(|e| io(what, path, e))?;
    match special_kind(m.file_type()) {
        None => Ok(m),
        Some(k) => Err(Error::invalid(format!("{what} {} is {k}, not a regular file", path.display()))),
    }
}

/// The bytes of the regular file at `path`, refused (InvalidArgument, naming both sizes)
/// when it holds more than `max_bytes`: a file larger than memory must be an error, not an
/// allocation failure that aborts the host.
pub(crate) fn read_bounded(path: &Path, what: &str, max_bytes: u64) -> Result<Vec<u8>> {
    check_regular_file(path, what)?;
    let f = OpenOptions::new().read(true).custom_flags(libc::O_NONBLOCK).open(path).map_err(|e| {
        if e.kind() == std::io::ErrorKind::NotFound {
            Error::not_found(format!("{what} {} not found", path.display()))
        } else {
            io(what, path, e)
        }
    })?;
    let len = check_opened(&f, what, path)?.len();
    let too_big = |n: u64| {
        Error::invalid(format!("{what} {} has {n} bytes, more than the {max_bytes} bytes it may have", path.display()))
    };
    if len > max_bytes {
        return Err(too_big(len));
    }
    let mut data = Vec::with_capacity(len as usize);
    // A file can grow while it is read: never read past the bound.
    f.take(max_bytes + 1).read_to_end(&mut data).map_err(|e| io(what, path, e))?;
    if data.len() as u64 > max_bytes {
        return Err(too_big(data.len() as u64));
    }
    Ok(data)
}

/// `path` may be written: an existing regular file, or a new file in an existing directory.
/// Checked before anything is written, so a refused path leaves nothing behind.
pub fn check_writable(path: &Path, what: &str) -> Result<()> {
    match std::fs::metadata(path) {
        Ok(m) => match special_kind(m.file_type()) {
            None => Ok(()),
            Some(k) => Err(Error::invalid(format!(
                "{what} {} is {k}, not a regular file: only a regular file (or a new one) is written",
                path.display()
            ))),
        },
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
            match std::fs::metadata(dir) {
                Ok(m) if m.is_dir() => Ok(()),
                Ok(_) => Err(Error::invalid(format!("{what} {}: {} is not a directory", path.display(), dir.display()))),
                Err(e) => Err(io(what, path, e)),
            }
        }
        Err(e) => Err(io(what, path, e)),
    }
}

/// Open `path` for appending (created if missing), refusing what `check_writable` refuses.
pub(crate) fn open_append(path: &Path, what: &str) -> Result<File> {
    check_writable(path, what)?;
    let f = OpenOptions::new()
        .create(true)
        .append(true)
        .custom_flags(libc::O_NONBLOCK)
        .open(path)
        .map_err(|e| io(what, path, e))?;
    check_opened(&f, what, path)?;
    Ok(f)
}

/// Create a new file (O_EXCL, never through a symlink) for writing: the temporary file of an
/// atomic save. A stale file of that name is replaced only when it is a regular file.
pub(crate) fn create_new(path: &Path, what: &str) -> Result<File> {
    if let Ok(m) = std::fs::symlink_metadata(path) {
        if m.is_file() {
            let _ = std::fs::remove_file(path);
        }
    }
    let f = OpenOptions::new()
        .write(true)
        .create_new(true)
        .custom_flags(libc::O_NOFOLLOW)
        .open(path)
        .map_err(|e| io(what, path, e))?;
    check_opened(&f, what, path)?;
    Ok(f)
}

/// The most bytes a file the library reads into memory may have: what this process may
/// allocate (`memory::available_bytes`), else 2^40.
pub(crate) fn max_read_bytes() -> u64 {
    crate::memory::available_bytes().map_or(1 << 40, |b| u64::try_from(b).unwrap_or(u64::MAX))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmpdir(name: &str) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("tfms3-files-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn mkfifo(p: &Path) {
        let c = std::ffi::CString::new(p.as_os_str().as_encoded_bytes()).unwrap();
        // SAFETY: a valid NUL-terminated path.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
    }

    #[test]
    fn special_files_are_neither_read_nor_written() {
        let d = tmpdir("special");
        let fifo = d.join("fifo");
        mkfifo(&fifo);
        for p in [fifo.as_path(), Path::new("/dev/null"), d.as_path()] {
            assert!(read_bounded(p, "x", 1 << 20).is_err(), "{}", p.display());
            assert!(check_writable(p, "x").is_err(), "{}", p.display());
            assert!(open_append(p, "x").is_err(), "{}", p.display());
        }
        assert!(check_writable(&d.join("missing/new"), "x").is_err()); // no such directory
        assert!(check_writable(&d.join("new"), "x").is_ok());
        let f = d.join("f");
        std::fs::write(&f, b"12345").unwrap();
        assert_eq!(read_bounded(&f, "x", 5).unwrap(), b"12345");
        let e = read_bounded(&f, "x", 4).unwrap_err();
        assert!(e.message.contains("5 bytes"), "{}", e.message);
        std::fs::remove_dir_all(&d).unwrap();
    }
}
