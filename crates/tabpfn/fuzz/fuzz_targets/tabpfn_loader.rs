//! Fuzz target: arbitrary bytes into the TabPFN checkpoint loader. Must return Ok or an
//! error, never panic, overflow or allocate from an unchecked size. A model that loads
//! also runs a small forward. Seed the corpus with tests/golden/model/tiny.ckpt.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(m) = tabpfn_v2::TabPfnModel::from_bytes(data) {
        let x = [0.5f32, -1.0, f32::NAN, 2.0, 0.0, 1.0, 3.0, -2.0, 0.25];
        let _ = m.forward(&x[..6], &[1.0, 2.0], &x[6..], 3);
    }
});
