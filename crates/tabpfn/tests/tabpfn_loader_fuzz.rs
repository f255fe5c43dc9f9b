//! Bounded random-mutation fuzzing of the TabPFN checkpoint loader (stable Rust; the
//! cargo-fuzz target in fuzz/ covers the same entry point with coverage guidance on nightly).
//!
//! Starting from the valid tiny checkpoint, each iteration applies one of: raw byte flips /
//! overwrites with interesting values, truncation, central-directory field edits, or a
//! mutation of `data.pkl` that is re-zipped with correct CRCs (so the unpickler and the
//! model builder are reached, not only the CRC check). The loader must return Ok or a
//! `TFMS3_CORRUPT_FILE` error, never panic; a successfully loaded model must run a small
//! forward without panicking.
//!
//! Default budget: 2000 iterations (well under a second). `TABPFN_FUZZ_SECONDS=N` runs for N
//! seconds instead (see fuzz/run.sh); `TABPFN_FUZZ_SEED` picks the seed.

mod common;

use common::write_zip;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::Path;
use std::time::{Duration, Instant};
use tabpfn_v2::internals::ZipArchive;
use tabpfn_v2::{ErrorKind, TabPfnModel};

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        // xorshift64*
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

const INTERESTING: [u32; 8] = [0, 1, 0x7F, 0xFF, 0xFFFF, 0x7FFF_FFFF, 0xFFFF_FFFF, 0x8000_0000];

fn mutate_bytes(rng: &mut Rng, b: &mut [u8], region: std::ops::Range<usize>) {
    if region.is_empty() {
        return;
    }
    for _ in 0..1 + rng.below(4) {
        let i = region.start + rng.below(region.len());
        match rng.below(4) {
            0 => b[i] ^= 1 << rng.below(8),
            1 => b[i] = rng.next() as u8,
            2 => {
                let v = INTERESTING[rng.below(INTERESTING.len())].to_le_bytes();
                let n = [1, 2, 4][rng.below(3)].min(b.len() - i);
                b[i..i + n].copy_from_slice(&v[..n]);
            }
            _ => {
                if b.len() > 1 {
                    let j = rng.below(b.len());
                    b.swap(i, j);
                }
            }
        }
    }
}

/// Ok(true): loaded (and ran a forward), Ok(false): refused with TFMS3_CORRUPT_FILE.
fn run_one(input: &[u8]) -> Result<bool, String> {
    let r = catch_unwind(AssertUnwindSafe(|| match TabPfnModel::from_bytes(input) {
        Ok(m) => {
            let x = [0.5f32, -1.0, f32::NAN, 2.0, 0.0, 1.0, 3.0, -2.0, 0.25];
            let _ = m.forward(&x[..6], &[1.0, 2.0], &x[6..], 3);
            Ok(true)
        }
        Err(e) if e.kind() == ErrorKind::Corrupt => Ok(false),
        Err(e) => Err(format!("unexpected status {e}")),
    }));
    match r {
        Ok(v) => v,
        Err(_) => Err("panic".into()),
    }
}

#[test]
fn fuzz_checkpoint_loader() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/model/tiny.ckpt");
    let base = std::fs::read(path).unwrap();
    let entries: Vec<(String, Vec<u8>)> = {
        let z = ZipArchive::new(&base).unwrap();
        z.names().iter().map(|n| (n.clone(), z.get(n).unwrap().to_vec())).collect()
    };
    let pkl_idx = entries.iter().position(|(n, _)| n.ends_with("data.pkl")).unwrap();
    let seed = std::env::var("TABPFN_FUZZ_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(0x5EED_u64);
    let budget = std::env::var("TABPFN_FUZZ_SECONDS").ok().and_then(|s| s.parse::<u64>().ok());
    let start = Instant::now();
    let mut rng = Rng(seed | 1);
    // Silence the default panic message for caught panics; we report them ourselves.
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let mut failures = Vec::new();
    let mut iters = 0u64;
    let mut loaded = 0u64;
    loop {
        match budget {
            Some(s) if start.elapsed() >= Duration::from_secs(s) => break,
            None if iters >= 2000 => break,
            _ => {}
        }
        iters += 1;
        let input = match rng.below(5) {
            0 => {
                let mut b = base.clone();
                let n = b.len();
                mutate_bytes(&mut rng, &mut b, 0..n);
                b
            }
            1 => base[..rng.below(base.len())].to_vec(),
            2 => {
                // Central directory + EOCD region (the last ~20% of a stored archive).
                let mut b = base.clone();
                let n = b.len();
                let cd = n - (n / 20).max(200).min(n);
                mutate_bytes(&mut rng, &mut b, cd..n);
                b
            }
            _ => {
                let mut e = entries.clone();
                let p = &mut e[pkl_idx].1;
                match rng.below(3) {
                    0 => {
                        let n = p.len();
                        mutate_bytes(&mut rng, p, 0..n);
                    }
                    1 => {
                        let n = rng.below(p.len());
                        p.truncate(n);
                    }
                    _ => {
                        // splice a random chunk of the pickle elsewhere
                        let a = rng.below(p.len());
                        let l = rng.below(64).min(p.len() - a);
                        let chunk = p[a..a + l].to_vec();
                        let at = rng.below(p.len());
                        p.splice(at..at, chunk);
                    }
                }
                if rng.below(4) == 0 {
                    // also damage a storage (consistently re-zipped)
                    let k = rng.below(e.len());
                    let d = &mut e[k].1;
                    let n = rng.below(d.len() + 1);
                    d.truncate(n);
                }
                write_zip(&e)
            }
        };
        match run_one(&input) {
            Ok(true) => loaded += 1,
            Ok(false) => {}
            Err(why) => {
                failures.push((why, input));
                if failures.len() >= 3 {
                    break;
                }
            }
        }
    }
    std::panic::set_hook(hook);
    for (i, (why, input)) in failures.iter().enumerate() {
        let out = std::env::temp_dir().join(format!("tabpfn_fuzz_failure_{i}.ckpt"));
        let _ = std::fs::write(&out, input);
        eprintln!("failure {i}: {why} (input saved to {})", out.display());
    }
    eprintln!("fuzz_checkpoint_loader: {iters} inputs in {:.1?}, {loaded} loaded and ran a forward", start.elapsed());
    assert!(failures.is_empty(), "{} loader failures (see stderr)", failures.len());
}
