//! Issue 33 ("hardening, round two"): every path the library opens is checked like the
//! checkpoint loader checks (regular file or a new file in an existing directory; no FIFO,
//! device or directory; never a rename over one), numbers are refused rather than bent, and
//! loaders refuse what cannot be.

use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::Duration;
use tfms3::env::{Env, StepOut};
use tfms3::{Config, EpisodeInfo, ErrorKind, Learner, Result};

fn cfg(variant: &str) -> Config {
    let mut c = Config::default();
    for (k, v) in [
        ("variant", variant),
        ("surrogate", "gp"),
        ("hidden_sizes", "16,16"),
        ("start_steps", "50"),
        ("batch_size", "16"),
        ("search_start", "200"),
        ("search_period", "200"),
        ("grad_window", "8"),
        ("subspace_rank", "3"),
        ("context_size", "3"),
        ("inner_iters", "2"),
        ("candidates", "16"),
    ] {
        c.set(k, v).unwrap();
    }
    c
}

struct Plant {
    n: u64,
}
impl Env for Plant {
    fn obs_dim(&self) -> usize {
        2
    }
    fn act_dim(&self) -> usize {
        1
    }
    fn reset(&mut self, _: u64, obs: &mut [f64]) -> Result<()> {
        obs.copy_from_slice(&[0.1, -0.1]);
        Ok(())
    }
    fn step(&mut self, a: &[f64], obs: &mut [f64]) -> Result<StepOut> {
        self.n += 1;
        obs.copy_from_slice(&[0.1 + 0.01 * a[0], -0.1]);
        Ok(StepOut { reward: -a[0] * a[0], terminated: false, truncated: self.n.is_multiple_of(10) })
    }
}

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tfms3_hardening_{name}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn mkfifo(p: &Path) {
    let c = std::ffi::CString::new(p.to_str().unwrap()).unwrap();
    // SAFETY: mkfifo reads a NUL-terminated path.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
}

fn is_fifo(p: &Path) -> bool {
    use std::os::unix::fs::FileTypeExt;
    std::fs::symlink_metadata(p).is_ok_and(|m| m.file_type().is_fifo())
}

/// Run `f` on a thread; a call that blocks (a FIFO opened) fails the test instead of hanging it.
fn within<T: Send + 'static>(secs: u64, what: &str, f: impl FnOnce() -> T + Send + 'static) -> T {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(f());
    });
    rx.recv_timeout(Duration::from_secs(secs)).unwrap_or_else(|_| panic!("{what}: still blocked after {secs} s"))
}

#[test]
fn a_save_never_replaces_a_fifo_a_device_or_a_directory() {
    let d = tmpdir("save");
    let fifo = d.join("fifo");
    mkfifo(&fifo);
    let sub = d.join("sub");
    std::fs::create_dir(&sub).unwrap();
    for (p, kind) in [(fifo.clone(), "a FIFO"), (PathBuf::from("/dev/null"), "a device"), (sub.clone(), "a directory")] {
        let e = within(20, "save", move || {
            let l = Learner::new(&cfg("td3"), 2, 1, &[-1.0], &[1.0]).unwrap();
            tfms3::checkpoint::save(&l, &p).unwrap_err()
        });
        assert_eq!(e.kind, ErrorKind::InvalidArgument, "{}", e.message);
        assert!(e.message.contains(kind), "{}", e.message);
    }
    assert!(is_fifo(&fifo), "the FIFO is still a FIFO");
    assert!(sub.is_dir());
    use std::os::unix::fs::FileTypeExt;
    assert!(std::fs::metadata("/dev/null").unwrap().file_type().is_char_device());
    // A missing folder is an error; nothing is left behind anywhere.
    let l = Learner::new(&cfg("td3"), 2, 1, &[-1.0], &[1.0]).unwrap();
    assert!(tfms3::checkpoint::save(&l, &d.join("missing/a.tfms3")).is_err());
    let names: Vec<String> = std::fs::read_dir(&d).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into()).collect();
    assert_eq!(names.len(), 2, "{names:?}");
    // A path longer than the OS allows is an error, not a shorter path.
    let long = d.join("x".repeat(300));
    let e = tfms3::checkpoint::save(&l, &long).unwrap_err();
    assert_eq!(e.kind, ErrorKind::Io, "{}", e.message);
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn a_search_log_on_a_fifo_is_refused_when_set_and_when_written() {
    let d = tmpdir("log");
    let fifo = d.join("search.jsonl");
    mkfifo(&fifo);
    // Through the C ABI: refused when set.
    let mut agent = std::ptr::null_mut();
    let mut cfg_h = std::ptr::null_mut();
    unsafe {
        use tfms3::ffi::{agent::*, config::*, search::*, tfms3_status};
        assert_eq!(tfms3_config_new(&mut cfg_h), tfms3_status::TFMS3_OK);
        assert_eq!(tfms3_agent_new(cfg_h, 2, 1, [-1.0].as_ptr(), [1.0].as_ptr(), &mut agent), tfms3_status::TFMS3_OK);
        tfms3_config_free(cfg_h);
        let p = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        assert_eq!(tfms3_search_log_path(agent, p.as_ptr()), tfms3_status::TFMS3_INVALID_ARGUMENT);
        let p = std::ffi::CString::new(d.join("nodir/search.jsonl").to_str().unwrap()).unwrap();
        assert_ne!(tfms3_search_log_path(agent, p.as_ptr()), tfms3_status::TFMS3_OK);
        let p = std::ffi::CString::new(d.join("search2.jsonl").to_str().unwrap()).unwrap();
        assert_eq!(tfms3_search_log_path(agent, p.as_ptr()), tfms3_status::TFMS3_OK);
        tfms3_agent_free(agent);
    }
    // A path that became a FIFO after it was set: the round's end is an error, not a hang.
    let f2 = fifo.clone();
    let e = within(60, "a round logging to a FIFO", move || {
        let mut l = Learner::new(&cfg("random"), 2, 1, &[-1.0], &[1.0]).unwrap();
        l.search.log_path = Some(f2);
        let mut env = Plant { n: 0 };
        let mut on_ep = |_: &EpisodeInfo| true;
        l.train(&mut env, 400, &mut on_ep).unwrap_err()
    });
    assert_eq!(e.kind, ErrorKind::InvalidArgument, "{}", e.message);
    assert!(e.message.contains("FIFO"), "{}", e.message);
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn a_tabpfn_model_on_a_fifo_is_refused_without_blocking() {
    let d = tmpdir("tabpfn");
    let fifo = d.join("model.ckpt");
    mkfifo(&fifo);
    let f2 = fifo.clone();
    let e = within(20, "agent creation with tabpfn_model = FIFO", move || {
        let mut c = cfg("tfms3");
        c.set("surrogate", "tabpfn").unwrap();
        c.set("tabpfn_model", f2.to_str().unwrap()).unwrap();
        Learner::new(&c, 2, 1, &[-1.0], &[1.0]).err().expect("refused")
    });
    assert!(e.message.contains("FIFO") || e.message.contains("not a regular file"), "{}", e.message);
    std::fs::remove_dir_all(&d).ok();
}
