//! Under an address-space limit (`ulimit -v 4000000`, set here with setrlimit for this test
//! process only), configurations that cannot fit are refused at creation with the byte count,
//! and a hostile checkpoint asking for huge networks is refused at load: the process never
//! aborts on an allocation (issue 15.2).

use tfms3::{Config, ErrorKind, Learner};

#[test]
fn sizes_that_cannot_fit_are_refused_before_allocating() {
    let lim = libc::rlimit { rlim_cur: 4_000_000 * 1024, rlim_max: libc::RLIM_INFINITY };
    // SAFETY: setrlimit reads the struct; it lowers the soft limit of this test process only.
    assert_eq!(unsafe { libc::setrlimit(libc::RLIMIT_AS, &lim) }, 0);
    let base = {
        let mut c = Config::default();
        c.set("variant", "td3").unwrap();
        c
    };
    let refused = |c: &Config, obs: usize, act: usize| {
        let e = Learner::new(c, obs, act, &vec![-1.0; act], &vec![1.0; act]).err().expect("refused");
        assert_eq!(e.kind, ErrorKind::InvalidArgument, "{}", e.message);
        assert!(e.message.contains("GiB") && e.message.contains("bytes"), "{}", e.message);
        e
    };
    refused(&base, 1 << 20, 6); // obs_dim 2^20: an 8 TB replay buffer
    for h in ["65536,65536,65536,65536,65536,65536,65536,65536", "20000,20000"] {
        let mut c = base.clone();
        c.set("hidden_sizes", h).unwrap();
        refused(&c, 17, 6);
    }
    // The C ABI's byte count says the same before anything is allocated.
    let mut c = base.clone();
    c.set("hidden_sizes", "20000,20000").unwrap();
    assert!(tfms3::internals::bytes_needed(&c, 17, 6) > 4_000_000 * 1024);
    // A hostile checkpoint: valid framing and CRC, a config asking for 65536-wide layers.
    let small = Learner::new(&base, 17, 6, &[-1.0; 6], &[1.0; 6]).unwrap();
    let bytes = tfms3::checkpoint::to_bytes(&small);
    let text = base.to_text();
    let hostile_text = text.replace("hidden_sizes=256,256", "hidden_sizes=65536,65536");
    assert_ne!(text, hostile_text);
    let mut payload = Vec::new();
    payload.extend_from_slice(&(hostile_text.len() as u64).to_le_bytes());
    payload.extend_from_slice(hostile_text.as_bytes());
    payload.extend_from_slice(&bytes[8 + text.len()..]);
    let mut file = b"TFMS3CKP".to_vec();
    file.extend_from_slice(&4u32.to_le_bytes());
    file.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    file.extend_from_slice(&payload);
    file.extend_from_slice(&crc32fast::hash(&payload).to_le_bytes());
    let e = tfms3::checkpoint::parse_file(&file).err().expect("refused");
    assert_eq!(e.kind, ErrorKind::CorruptFile, "{}", e.message);
    // Refused before anything is allocated: the networks it describes cannot be in the file.
    assert!(e.message.contains("networks of") && e.message.contains("bytes"), "{}", e.message);
    // A default agent still fits.
    Learner::new(&base, 17, 6, &[-1.0; 6], &[1.0; 6]).unwrap();
}
