//! Fuzz target: arbitrary bytes into the tfms3 checkpoint loader. It must return Ok or an
//! error: never panic, overflow, or allocate from a size the file does not back. The framed
//! file goes through `parse_file` (magic, version, length, CRC); since a mutated byte almost
//! always breaks the CRC, the payload inside a framed input also goes straight to the decoder
//! (`from_bytes`), which is where the sizes and values are checked. A payload that loads must
//! save to the same bytes (the format has one encoding) and take a step.
#![no_main]
use libfuzzer_sys::fuzz_target;

fn exercise(mut l: tfms3::Learner) {
    let payload = tfms3::checkpoint::to_bytes(&l);
    let again = tfms3::checkpoint::from_bytes(&payload).expect("a loaded checkpoint reloads");
    assert_eq!(tfms3::checkpoint::to_bytes(&again), payload, "one encoding");
    let (od, ad) = (l.agent.obs_dim, l.agent.act_dim);
    let obs = vec![0.25; od];
    let mut act = vec![0.0; ad];
    l.reset_episode();
    let _ = l.step(&obs, 0.0, false, false, &mut act);
    let _ = l.step(&obs, 1.0, false, true, &mut act);
}

fuzz_target!(|data: &[u8]| {
    if let Ok(l) = tfms3::checkpoint::parse_file(data) {
        exercise(l);
    }
    let payload = if data.len() >= 24 && &data[..8] == b"TFMS3CKP" { &data[20..data.len() - 4] } else { data };
    if let Ok(l) = tfms3::checkpoint::from_bytes(payload) {
        exercise(l);
    }
});
