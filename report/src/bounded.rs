//! Reading a file from a user's disk within a size bound (issue 37): a `gaze.csv` linked to
//! `/dev/zero` made the CSV reader grow one record until a 4 GiB allocation aborted, and a
//! `recording.json` or label file of 2 GiB was read whole. Every parser's file is opened here:
//! it must be a regular file (not a device, pipe or folder), its size from `stat` within the
//! bound, and the bound holds again while reading (a file that grows, or lies); a text format
//! may also bound its lines, so one record cannot grow without end. Past a bound the read
//! fails with an I/O error saying which bound, which the caller reports with the file's path.

use std::fs::File;
use std::io::{self, Read};
use std::path::Path;

/// How much of a file a parser may read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FileBound {
    /// Bytes in all.
    pub bytes: u64,
    /// Bytes of one line at most (none: not a line format).
    pub line_bytes: Option<u64>,
}

impl FileBound {
    /// A metadata or label file (JSON, YAML, a label `.txt`): 16 MiB, thousands of times what
    /// one holds.
    pub const SMALL: Self = Self {
        bytes: 16 << 20,
        line_bytes: None,
    };

    /// At most `bytes`, lines unbounded.
    pub const fn of(bytes: u64) -> Self {
        Self {
            bytes,
            line_bytes: None,
        }
    }

    /// A line-oriented text of at most `bytes`, each line at most `line_bytes`.
    pub const fn lines(bytes: u64, line_bytes: u64) -> Self {
        Self {
            bytes,
            line_bytes: Some(line_bytes),
        }
    }
}

/// A reader that fails past its bound.
#[derive(Debug)]
pub struct Bounded<R> {
    inner: R,
    bound: FileBound,
    read: u64,
    since_newline: u64,
}

impl<R> Bounded<R> {
    /// `inner` under `bound`.
    pub fn new(inner: R, bound: FileBound) -> Self {
        Self {
            inner,
            bound,
            read: 0,
            since_newline: 0,
        }
    }
}

impl<R: Read> Read for Bounded<R> {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        // One byte past the bound tells "exactly at it" from "over it".
        let room = (self.bound.bytes + 1).saturating_sub(self.read);
        let want = buf.len().min(usize::try_from(room).unwrap_or(usize::MAX));
        let n = self.inner.read(&mut buf[..want])?;
        self.read += n as u64;
        if self.read > self.bound.bytes {
            return Err(io::Error::new(
                io::ErrorKind::FileTooLarge,
                format!(
                    "more than {} bytes, the most this file may hold",
                    self.bound.bytes
                ),
            ));
        }
        if let Some(max) = self.bound.line_bytes {
            let mut parts = buf[..n].split(|&b| b == b'\n');
            let first = parts.next().map_or(0, <[u8]>::len) as u64;
            let mut longest = self.since_newline + first;
            self.since_newline = longest;
            for part in parts {
                longest = longest.max(part.len() as u64);
                self.since_newline = part.len() as u64;
            }
            if longest > max {
                return Err(io::Error::new(
                    io::ErrorKind::InvalidData,
                    format!("a line longer than {max} bytes"),
                ));
            }
        }
        Ok(n)
    }
}

/// Open `path` for reading under `bound`: a regular file (links followed) whose size is within
/// it. Checked before opening too: opening a named pipe would wait for a writer.
pub fn open(path: &Path, bound: FileBound) -> io::Result<Bounded<File>> {
    regular_within(&std::fs::metadata(path)?, bound)?;
    let file = File::open(path)?;
    regular_within(&file.metadata()?, bound)?;
    Ok(Bounded::new(file, bound))
}

fn regular_within(meta: &std::fs::Metadata, bound: FileBound) -> io::Result<()> {
    if !meta.is_file() {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            "not a regular file (a device, a pipe or a folder)",
        ));
    }
    if meta.len() > bound.bytes {
        return Err(io::Error::new(
            io::ErrorKind::FileTooLarge,
            format!(
                "{} bytes, more than the {} bytes this file may hold",
                meta.len(),
                bound.bytes
            ),
        ));
    }
    Ok(())
}

/// The whole of `path` under `bound`.
pub fn read(path: &Path, bound: FileBound) -> io::Result<Vec<u8>> {
    let mut file = open(path, bound)?;
    let mut bytes = Vec::new();
    file.read_to_end(&mut bytes)?;
    Ok(bytes)
}

/// The whole of `path` as UTF-8 text under `bound`.
pub fn read_to_string(path: &Path, bound: FileBound) -> io::Result<String> {
    let mut file = open(path, bound)?;
    let mut text = String::new();
    file.read_to_string(&mut text)?;
    Ok(text)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_device_a_file_over_its_bound_and_an_endless_line_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let zero = dir.path().join("gaze.csv");
        std::os::unix::fs::symlink("/dev/zero", &zero).unwrap();
        let e = read(&zero, FileBound::SMALL).unwrap_err();
        assert!(e.to_string().contains("not a regular file"), "{e}");
        // A named pipe is refused before it is opened (opening would wait for a writer).
        let fifo = dir.path().join("fifo.csv");
        assert!(
            std::process::Command::new("mkfifo")
                .arg(&fifo)
                .status()
                .unwrap()
                .success()
        );
        let e = read(&fifo, FileBound::SMALL).unwrap_err();
        assert!(e.to_string().contains("not a regular file"), "{e}");
        // Read from the device itself, the bounds stop it.
        let dev = File::open("/dev/zero").unwrap();
        let mut sink = Vec::new();
        let e = Bounded::new(dev, FileBound::of(1 << 20))
            .read_to_end(&mut sink)
            .unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::FileTooLarge, "{e}");
        assert!(sink.len() <= (1 << 20) + 1);
        let dev = File::open("/dev/zero").unwrap();
        let e = Bounded::new(dev, FileBound::lines(1 << 30, 64 << 10))
            .read_to_end(&mut Vec::new())
            .unwrap_err();
        assert!(
            e.to_string().contains("a line longer than 65536 bytes"),
            "{e}"
        );
        // From stat, before reading.
        let big = dir.path().join("recording.json");
        std::fs::write(&big, vec![b' '; 2000]).unwrap();
        let e = read(&big, FileBound::of(1000)).unwrap_err();
        assert!(
            e.to_string().contains("2000 bytes, more than the 1000"),
            "{e}"
        );
        // At the bound, and lines at their bound, are fine.
        assert_eq!(read(&big, FileBound::of(2000)).unwrap().len(), 2000);
        let text = dir.path().join("a.csv");
        std::fs::write(&text, "abc\ndef\n").unwrap();
        assert_eq!(
            read_to_string(&text, FileBound::lines(8, 3)).unwrap(),
            "abc\ndef\n"
        );
        assert!(read_to_string(&text, FileBound::lines(8, 2)).is_err());
    }
}
