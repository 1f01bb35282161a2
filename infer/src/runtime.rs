//! Where the ONNX Runtime library comes from.
//!
//! `ort` is built with `load-dynamic`: nothing is linked or downloaded at build time, and the
//! shared library is opened when the first session is made. We look for it in this order:
//! 1. `ORT_DYLIB_PATH` (a file), for users with their own build (GPU wheels, system installs);
//! 2. the project cache `~/.cache/gazegate/onnxruntime/<ORT_VERSION>/`, where [`install`] (and
//!    `scripts/onnxruntime`) put the library of the pinned PyPI `onnxruntime` wheel
//!    (`pip install --no-deps --target`, no system install);
//! 3. otherwise [`Error::OnnxRuntimeMissing`], which says how to get it.
//!
//! `ORT_VERSION` is pinned to what `ort`'s `api-31` feature expects (ONNX Runtime ≥ 1.31; a 1.30
//! library is refused, `shared/design/rust-ecosystem.md` §2).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use crate::Error;

/// The ONNX Runtime release the project provisions (PyPI `onnxruntime`).
pub const ORT_VERSION: &str = "1.31.1";

/// The environment variable naming a library file to use instead of the cache.
pub const DYLIB_ENV: &str = "ORT_DYLIB_PATH";

/// The cache folder: `$GAZEGATE_CACHE` or `$XDG_CACHE_HOME/gazegate` or `~/.cache/gazegate`,
/// then `onnxruntime/<ORT_VERSION>`.
pub fn cache_dir() -> PathBuf {
    let base = std::env::var_os("GAZEGATE_CACHE")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("XDG_CACHE_HOME").map(|d| PathBuf::from(d).join("gazegate")))
        .or_else(|| {
            std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache").join("gazegate"))
        })
        .unwrap_or_else(|| PathBuf::from(".cache/gazegate"));
    base.join("onnxruntime").join(ORT_VERSION)
}

/// The library file inside an installed wheel (it ships only the versioned name on Linux).
fn library_in(dir: &Path) -> PathBuf {
    let capi = dir.join("onnxruntime").join("capi");
    if cfg!(target_os = "macos") {
        capi.join(format!("libonnxruntime.{ORT_VERSION}.dylib"))
    } else if cfg!(target_os = "windows") {
        capi.join("onnxruntime.dll")
    } else {
        capi.join(format!("libonnxruntime.so.{ORT_VERSION}"))
    }
}

/// Where a library was found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LibrarySource {
    /// From `ORT_DYLIB_PATH`.
    Environment(PathBuf),
    /// From the project cache.
    Cache(PathBuf),
}

impl LibrarySource {
    /// The library file.
    pub fn path(&self) -> &Path {
        match self {
            LibrarySource::Environment(p) | LibrarySource::Cache(p) => p,
        }
    }
}

/// Find the library (`ORT_DYLIB_PATH`, then the cache).
///
/// # Errors
/// [`Error::OnnxRuntimeMissing`] when `ORT_DYLIB_PATH` names a missing file or neither is there.
pub fn locate() -> Result<LibrarySource, Error> {
    if let Some(p) = std::env::var_os(DYLIB_ENV).filter(|p| !p.is_empty()) {
        let p = PathBuf::from(p);
        if p.is_file() {
            return Ok(LibrarySource::Environment(p));
        }
        return Err(Error::OnnxRuntimeMissing {
            looked: vec![p],
            hint: format!("{DYLIB_ENV} names a file that does not exist"),
        });
    }
    let cached = library_in(&cache_dir());
    if cached.is_file() {
        return Ok(LibrarySource::Cache(cached));
    }
    Err(Error::OnnxRuntimeMissing {
        looked: vec![cached],
        hint: format!(
            "run scripts/onnxruntime (installs the onnxruntime {ORT_VERSION} wheel from PyPI into that folder) or set {DYLIB_ENV} to a libonnxruntime {ORT_VERSION} or newer"
        ),
    })
}

/// Install the pinned wheel's library into [`cache_dir`] with `python3 -m pip install --no-deps
/// --target` (the same command as `scripts/onnxruntime`), unless it is there already. Needs
/// Python with pip and access to PyPI.
pub fn install() -> Result<PathBuf, Error> {
    let dir = cache_dir();
    let lib = library_in(&dir);
    if lib.is_file() {
        return Ok(lib);
    }
    let python = std::env::var("PYTHON").unwrap_or_else(|_| "python3".into());
    let status = std::process::Command::new(&python)
        // No root-user warning: the install goes into our cache folder, not the system.
        .args([
            "-m",
            "pip",
            "install",
            "--quiet",
            "--disable-pip-version-check",
            "--root-user-action=ignore",
            "--no-deps",
            "--only-binary=:all:",
            "--target",
        ])
        .arg(&dir)
        .arg(format!("onnxruntime=={ORT_VERSION}"))
        .status()
        .map_err(|e| Error::OnnxRuntimeInstall {
            reason: format!("cannot run {python}: {e}"),
        })?;
    if !status.success() || !lib.is_file() {
        return Err(Error::OnnxRuntimeInstall {
            reason: format!(
                "{python} -m pip install onnxruntime=={ORT_VERSION} into {} failed ({status})",
                dir.display()
            ),
        });
    }
    Ok(lib)
}

static ENVIRONMENT: OnceLock<Result<ort::environment::Environment, String>> = OnceLock::new();

/// The process-wide ONNX Runtime environment, loading the library on first use.
pub(crate) fn environment() -> Result<&'static ort::environment::Environment, Error> {
    let env = ENVIRONMENT.get_or_init(|| {
        let source = locate().map_err(|e| e.to_string())?;
        let builder = ort::init_from(source.path())
            .map_err(|e| format!("{}: {e}", source.path().display()))?;
        builder
            .with_name("gazegate")
            .build()
            .map_err(|e| format!("creating the ONNX Runtime environment: {e}"))
    });
    env.as_ref().map_err(|reason| Error::OnnxRuntime {
        reason: reason.clone(),
    })
}
