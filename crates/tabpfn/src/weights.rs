//! Where the TabPFN v2 regressor checkpoint comes from. Nothing is ever downloaded.
//!
//! Order: an explicit path; else the environment variable `TFMS3_TABPFN_MODEL`; else the
//! file the official `tabpfn` 2.2.1 package would use, `tabpfn-v2-regressor.ckpt` in its
//! cache directory (`model_loading._user_cache_dir` / `settings.tabpfn.model_cache_dir`):
//! `$TABPFN_MODEL_CACHE_DIR`, else `$XDG_CACHE_HOME/tabpfn`, else `~/.cache/tabpfn`
//! (`~/Library/Caches/tabpfn` on macOS, `%APPDATA%\tabpfn` on Windows).
//! A missing file is an [`ErrorKind::NotFound`](crate::ErrorKind::NotFound) error that
//! says where to put it and where to get it.

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// File name of the official v2 regressor checkpoint.
pub const DEFAULT_FILENAME: &str = "tabpfn-v2-regressor.ckpt";
/// Hugging Face repository of the official checkpoint.
pub const HF_REPO: &str = "Prior-Labs/TabPFN-v2-reg";
/// Environment variable naming the checkpoint file.
pub const ENV_MODEL: &str = "TFMS3_TABPFN_MODEL";

/// The official package's model cache directory, given an environment lookup.
///
/// Port of `tabpfn.model_loading._user_cache_dir` with `settings.tabpfn.model_cache_dir`
/// (`TABPFN_MODEL_CACHE_DIR`) (tabpfn 2.2.1).
pub fn official_cache_dir_with(env: &dyn Fn(&str) -> Option<String>) -> Option<PathBuf> {
    let nonempty = |k: &str| env(k).filter(|v| !v.trim().is_empty());
    if let Some(d) = nonempty("TABPFN_MODEL_CACHE_DIR") {
        return Some(PathBuf::from(d));
    }
    if cfg!(target_os = "windows") {
        return nonempty("APPDATA").map(|d| PathBuf::from(d).join("tabpfn"));
    }
    let home = nonempty("HOME").map(PathBuf::from);
    if cfg!(target_os = "macos") {
        return home.map(|h| h.join("Library").join("Caches").join("tabpfn"));
    }
    if let Some(x) = nonempty("XDG_CACHE_HOME") {
        return Some(PathBuf::from(x).join("tabpfn"));
    }
    home.map(|h| h.join(".cache").join("tabpfn"))
}

/// [`official_cache_dir_with`] on the process environment.
///
/// Port of `tabpfn.model_loading._user_cache_dir` (tabpfn 2.2.1).
pub fn official_cache_dir() -> Option<PathBuf> {
    official_cache_dir_with(&|k| std::env::var(k).ok())
}

fn how_to_get(target: &str) -> String {
    format!(
        "get {DEFAULT_FILENAME} from the Hugging Face repository {HF_REPO} \
         (https://huggingface.co/{HF_REPO}) and put it at {target}, or set {ENV_MODEL} \
         to its path; tfms3 never downloads it"
    )
}

/// Resolve the checkpoint path with an explicit environment lookup (testable).
///
/// Port of `tabpfn.model_loading.resolve_model_path(model_path, "regressor")` (tabpfn 2.2.1), plus
/// `TFMS3_TABPFN_MODEL`; never downloads.
pub fn resolve_model_path_with(explicit: Option<&Path>, env: &dyn Fn(&str) -> Option<String>) -> Result<PathBuf> {
    if let Some(p) = explicit {
        if p.is_file() {
            return Ok(p.to_path_buf());
        }
        if let Ok(m) = std::fs::metadata(p) {
            // It exists but is no regular file: say so (a FIFO would block, /dev/zero never ends).
            let kind = if m.is_dir() { "a directory" } else { "not a regular file (a FIFO, socket or device)" };
            return Err(Error::invalid(format!("TabPFN checkpoint {} is {kind}", p.display())));
        }
        return Err(Error::not_found(format!(
            "TabPFN checkpoint {} does not exist; {}",
            p.display(),
            how_to_get(&p.display().to_string())
        )));
    }
    if let Some(v) = env(ENV_MODEL).filter(|v| !v.trim().is_empty()) {
        let p = PathBuf::from(&v);
        if p.is_file() {
            return Ok(p);
        }
        return Err(Error::not_found(format!("{ENV_MODEL}={v} does not name an existing file; {}", how_to_get(&v))));
    }
    match official_cache_dir_with(env) {
        Some(dir) => {
            let p = dir.join(DEFAULT_FILENAME);
            if p.is_file() {
                Ok(p)
            } else {
                Err(Error::not_found(format!(
                    "no TabPFN checkpoint given and {} does not exist; {}",
                    p.display(),
                    how_to_get(&p.display().to_string())
                )))
            }
        }
        None => Err(Error::not_found(format!(
            "no TabPFN checkpoint given and no cache directory could be determined (HOME unset); {}",
            how_to_get("a path of your choice")
        ))),
    }
}

/// Resolve the checkpoint path from an explicit path or the process environment.
///
/// Port of `tabpfn.model_loading.resolve_model_path` (tabpfn 2.2.1).
pub fn resolve_model_path(explicit: Option<&Path>) -> Result<PathBuf> {
    resolve_model_path_with(explicit, &|k| std::env::var(k).ok())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::ErrorKind;
    use std::collections::HashMap;

    fn envf(m: HashMap<&'static str, String>) -> impl Fn(&str) -> Option<String> {
        move |k| m.get(k).cloned()
    }

    #[test]
    fn missing_everywhere_is_not_found_with_instructions() {
        let dir = std::env::temp_dir().join(format!("tfms3-weights-test-{}", std::process::id()));
        let env = envf(HashMap::from([("XDG_CACHE_HOME", dir.display().to_string()), ("HOME", "/nonexistent".into())]));
        let e = resolve_model_path_with(None, &env).unwrap_err();
        assert_eq!(e.kind(), ErrorKind::NotFound);
        assert!(e.message().contains(HF_REPO) && e.message().contains(DEFAULT_FILENAME) && e.message().contains("tabpfn"));
        assert!(e.message().contains(&dir.join("tabpfn").display().to_string()));
    }

    #[test]
    fn order_explicit_env_cache() {
        let dir = std::env::temp_dir().join(format!("tfms3-weights-order-{}", std::process::id()));
        let cache = dir.join("cache");
        std::fs::create_dir_all(cache.join("tabpfn")).unwrap();
        let cached = cache.join("tabpfn").join(DEFAULT_FILENAME);
        std::fs::write(&cached, b"x").unwrap();
        let other = dir.join("other.ckpt");
        std::fs::write(&other, b"x").unwrap();
        let env = envf(HashMap::from([("XDG_CACHE_HOME", cache.display().to_string())]));
        assert_eq!(resolve_model_path_with(None, &env).unwrap(), cached);
        let env2 =
            envf(HashMap::from([("XDG_CACHE_HOME", cache.display().to_string()), (ENV_MODEL, other.display().to_string())]));
        assert_eq!(resolve_model_path_with(None, &env2).unwrap(), other);
        assert_eq!(resolve_model_path_with(Some(&cached), &env2).unwrap(), cached);
        let env3 = envf(HashMap::from([("TABPFN_MODEL_CACHE_DIR", dir.display().to_string())]));
        assert_eq!(resolve_model_path_with(None, &env3).unwrap_err().kind(), ErrorKind::NotFound);
        let e = resolve_model_path_with(Some(&dir.join("nope.ckpt")), &env).unwrap_err();
        assert_eq!(e.kind(), ErrorKind::NotFound);
        std::fs::remove_dir_all(&dir).ok();
    }
}
