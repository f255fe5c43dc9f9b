//! `tfms3_config`: an opaque handle on a `crate::config::Config`, and the `tfms3_config_*`
//! functions. Keys by name (`tfms3_config_set` / `_get`) are the only way in or out.
//!
//! Why a handle rather than a by-value struct with a leading size field (issue 17, item 3):
//! a size field lets a newer library tell an older host's struct apart, but it still
//! freezes the order and the types of every existing field, it makes every host recompile
//! against the struct to see a new key, and every binding (Python's ctypes, the FMU test
//! harness) still has to mirror the layout by hand. The path buffer of `tabpfn_model` would
//! stay a fixed limit of the ABI. Behind a handle the layout is the library's own business:
//! a minor release adds keys (they appear in `tfms3_config_set`, `_get` and `_to_json` at
//! once), and a host written against an older header keeps working with the defaults of the
//! keys it does not know. The price is a `_new` / `_free` pair and a call per key, which
//! hosts already made (`tfms3_config_set` has been the documented way to change a key).
//!
//! Threading: unlike an agent, a config has no callbacks and each call holds it for
//! microseconds, so it sits behind a read-write lock instead of the agents' in-use flag
//! (`agent::Held`): a `TFMS3_BUSY` would make two threads that build agents from one shared
//! config fail for nothing. Reads run in parallel, `tfms3_config_set` waits for them.

use super::{cstr, guard, guard_or_default, tfms3_status, write_str};
use crate::config::Config;
use crate::error::{Error, Result};
use std::ffi::c_char;
use std::sync::{PoisonError, RwLock, RwLockReadGuard};

/// Every hyperparameter of TD3 and of the TFM-S3 search. Opaque.
///
/// `tfms3_config_new()` gives the defaults; change keys by name with `tfms3_config_set()`
/// (the keys are listed in the README), pass it to `tfms3_agent_new()` (which copies it, so
/// the config may be changed or freed right after), free it with `tfms3_config_free()`.
/// A config may be used from several threads at once: `tfms3_config_set` waits for the
/// calls reading it, which run in parallel. Freeing it while another call uses it is
/// undefined behaviour, as for every handle.
pub struct tfms3_config {
    config: RwLock<Config>,
}

impl tfms3_config {
    fn boxed(config: Config) -> *mut tfms3_config {
        Box::into_raw(Box::new(tfms3_config { config: RwLock::new(config) }))
    }
}

/// The config behind `cfg`, held for reading. A panic inside a call cannot leave a config
/// half set (`Config::set` assigns a checked copy), so a poisoned lock is still good.
pub(crate) unsafe fn config_ref<'a>(cfg: *const tfms3_config) -> Result<RwLockReadGuard<'a, Config>> {
    let c = cfg.as_ref().ok_or_else(|| Error::null("cfg"))?;
    Ok(c.config.read().unwrap_or_else(PoisonError::into_inner))
}

/// Store a new handle on `config` in `*cfg_out`.
pub(crate) unsafe fn give(config: Config, cfg_out: *mut *mut tfms3_config) -> Result<()> {
    if cfg_out.is_null() {
        return Err(Error::null("cfg_out"));
    }
    *cfg_out = tfms3_config::boxed(config);
    Ok(())
}

/// A new configuration with the defaults: Fujimoto's TD3 defaults and the paper's search
/// defaults. On success `*cfg_out` receives a handle to free with `tfms3_config_free`; on
/// failure it is set to NULL.
///
/// # Safety
/// `cfg_out` writable.
#[no_mangle]
pub unsafe extern "C" fn tfms3_config_new(cfg_out: *mut *mut tfms3_config) -> tfms3_status {
    guard(|| {
        if !cfg_out.is_null() {
            *cfg_out = std::ptr::null_mut();
        }
        give(Config::default(), cfg_out)
    })
}

/// A new configuration with the same values as `cfg` (to derive variants of one base
/// configuration). On success `*cfg_out` receives a handle to free with `tfms3_config_free`;
/// on failure it is set to NULL.
///
/// # Safety
/// `cfg` a valid config; `cfg_out` writable.
#[no_mangle]
pub unsafe extern "C" fn tfms3_config_clone(cfg: *const tfms3_config, cfg_out: *mut *mut tfms3_config) -> tfms3_status {
    guard(|| {
        if !cfg_out.is_null() {
            *cfg_out = std::ptr::null_mut();
        }
        let c = config_ref(cfg)?.clone();
        give(c, cfg_out)
    })
}

/// Free a configuration. NULL is a no-op. Agents created from it keep their own copy.
///
/// # Safety
/// `cfg` must come from `tfms3_config_new` / `_clone` / `tfms3_agent_config`, no other call
/// may be using it, and it must not be used afterwards.
#[no_mangle]
pub unsafe extern "C" fn tfms3_config_free(cfg: *mut tfms3_config) {
    if !cfg.is_null() {
        guard_or_default(|| drop(Box::from_raw(cfg)));
    }
}

/// The bytes an agent with this configuration and these sizes needs once its replay buffer
/// is full (networks, optimizer state, buffer, batch workspaces, the search's history and
/// basis), computed without allocating. `tfms3_agent_new` refuses a configuration that needs
/// more than this process may use (the machine's memory or `ulimit -v`). Sizes an agent may
/// not have (0, or beyond 2^20 observations / 2^16 actions) give `TFMS3_DIMENSION_MISMATCH`.
///
/// # Safety
/// `cfg` a valid config; `bytes_out` writable.
#[no_mangle]
pub unsafe extern "C" fn tfms3_memory_bytes(
    cfg: *const tfms3_config,
    obs_dim: u32,
    act_dim: u32,
    bytes_out: *mut u64,
) -> tfms3_status {
    guard(|| {
        let c = config_ref(cfg)?;
        c.validate()?;
        let out = bytes_out.as_mut().ok_or_else(|| Error::null("bytes_out"))?;
        crate::agent::check_dims(obs_dim as usize, act_dim as usize)?;
        *out = u64::try_from(crate::memory::bytes_needed(&c, obs_dim as usize, act_dim as usize)).unwrap_or(u64::MAX);
        Ok(())
    })
}

/// Set one hyperparameter by name from text, e.g. `("lr_actor", "1e-3")`,
/// `("hidden_sizes", "256,256")`, `("variant", "tfms3")`. Unknown keys and out-of-range
/// values give `TFMS3_INVALID_ARGUMENT` with a message naming the key; `cfg` is then
/// unchanged. The keys are listed in the README (`tfms3 config-keys` prints them).
/// Rules across keys (e.g. `accept = validated` needs `holdout_episodes > 0`) are checked by
/// `tfms3_config_validate()` and `tfms3_agent_new()`, so keys can be set in any order.
///
/// # Safety
/// `cfg` a valid config; `key` and `value` NUL-terminated strings.
#[no_mangle]
pub unsafe extern "C" fn tfms3_config_set(cfg: *mut tfms3_config, key: *const c_char, value: *const c_char) -> tfms3_status {
    guard(|| {
        let c = cfg.as_ref().ok_or_else(|| Error::null("cfg"))?;
        let k = cstr(key, "key")?;
        let v = cstr(value, "value")?;
        c.config.write().unwrap_or_else(PoisonError::into_inner).set(k, v)
    })
}

/// Write the value of one key as text (NUL-terminated, what `tfms3_config_set` parses back)
/// into `buf` of `buf_len` bytes. An unknown key gives `TFMS3_INVALID_ARGUMENT`; a buffer too
/// small gives `TFMS3_INVALID_ARGUMENT` and writes nothing.
///
/// # Safety
/// `cfg` a valid config; `key` NUL-terminated; `buf` writable for `buf_len` bytes.
#[no_mangle]
pub unsafe extern "C" fn tfms3_config_get(
    cfg: *const tfms3_config,
    key: *const c_char,
    buf: *mut c_char,
    buf_len: usize,
) -> tfms3_status {
    guard(|| {
        let v = config_ref(cfg)?.get(cstr(key, "key")?)?;
        write_str(&v, buf, buf_len, std::ptr::null_mut())
    })
}

/// Write the whole configuration as a JSON object (NUL-terminated) into `buf`.
/// `needed_out` (may be NULL) receives the size needed; call with `buf_len = 0` to ask.
///
/// # Safety
/// `cfg` a valid config; `buf` writable for `buf_len` bytes (may be NULL when `buf_len` is 0).
#[no_mangle]
pub unsafe extern "C" fn tfms3_config_to_json(
    cfg: *const tfms3_config,
    buf: *mut c_char,
    buf_len: usize,
    needed_out: *mut usize,
) -> tfms3_status {
    guard(|| {
        let s = config_ref(cfg)?.to_json();
        if buf_len == 0 && !needed_out.is_null() {
            *needed_out = s.len() + 1;
            return Ok(());
        }
        write_str(&s, buf, buf_len, needed_out)
    })
}

/// Check the rules across keys (e.g. `accept = validated` needs `holdout_episodes > 0`),
/// which `tfms3_agent_new()` checks too; each key's own range was checked when it was set.
///
/// # Safety
/// `cfg` a valid config or NULL (`TFMS3_NULL_POINTER`).
#[no_mangle]
pub unsafe extern "C" fn tfms3_config_validate(cfg: *const tfms3_config) -> tfms3_status {
    guard(|| config_ref(cfg)?.validate())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::ffi::CString;
    use std::ptr::null_mut;

    fn get(cfg: *const tfms3_config, key: &str) -> String {
        let k = CString::new(key).unwrap();
        let mut buf = [0 as c_char; 256];
        assert_eq!(unsafe { tfms3_config_get(cfg, k.as_ptr(), buf.as_mut_ptr(), buf.len()) }, tfms3_status::TFMS3_OK);
        unsafe { std::ffi::CStr::from_ptr(buf.as_ptr()) }.to_str().unwrap().to_string()
    }

    fn set(cfg: *mut tfms3_config, key: &str, value: &str) -> tfms3_status {
        let (k, v) = (CString::new(key).unwrap(), CString::new(value).unwrap());
        unsafe { tfms3_config_set(cfg, k.as_ptr(), v.as_ptr()) }
    }

    #[test]
    fn a_clone_is_independent_and_every_key_goes_through_the_handle() {
        let mut a = null_mut();
        assert_eq!(unsafe { tfms3_config_new(&mut a) }, tfms3_status::TFMS3_OK);
        for (k, v) in [("hidden_sizes", "64,32,16"), ("variant", "oneshot"), ("common_seed", "false"), ("tabpfn_model", "/m.ckpt"), ("tabpfn_device", "cuda:3")] {
            assert_eq!(set(a, k, v), tfms3_status::TFMS3_OK, "{k}");
            assert_eq!(get(a, k), v);
        }
        let mut b = null_mut();
        assert_eq!(unsafe { tfms3_config_clone(a, &mut b) }, tfms3_status::TFMS3_OK);
        assert_eq!(set(b, "variant", "random"), tfms3_status::TFMS3_OK);
        assert_eq!((get(a, "variant"), get(b, "variant")), ("oneshot".into(), "random".into()));
        assert_eq!(get(b, "tabpfn_device"), "cuda:3");
        // Every key of the table is reachable by name, so nothing needs a struct field.
        for k in crate::config::KEYS {
            let v = get(a, k.name);
            assert_eq!(set(b, k.name, &v), tfms3_status::TFMS3_OK, "{}", k.name);
        }
        assert_eq!(*unsafe { config_ref(a) }.unwrap(), *unsafe { config_ref(b) }.unwrap());
        unsafe {
            tfms3_config_free(a);
            tfms3_config_free(b);
        }
    }

    #[test]
    fn parallel_readers_and_a_writer() {
        let mut c = null_mut();
        assert_eq!(unsafe { tfms3_config_new(&mut c) }, tfms3_status::TFMS3_OK);
        let addr = c as usize;
        std::thread::scope(|s| {
            for t in 0..4 {
                s.spawn(move || {
                    let c = addr as *mut tfms3_config;
                    for i in 0..200 {
                        if t == 0 {
                            assert_eq!(set(c, "seed", &i.to_string()), tfms3_status::TFMS3_OK);
                        } else {
                            assert_eq!(unsafe { tfms3_config_validate(c) }, tfms3_status::TFMS3_OK);
                            get(c, "seed").parse::<u64>().unwrap();
                        }
                    }
                });
            }
        });
        assert_eq!(get(c, "seed"), "199");
        unsafe { tfms3_config_free(c) };
    }
}
