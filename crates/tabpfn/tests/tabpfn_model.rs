//! TabPFN v2 loader + model forward against golden data from the official tabpfn 2.2.1
//! (made by tests/golden/model/generate.py), and the loader against hostile files.

mod common;

use common::write_zip;
use std::path::{Path, PathBuf};
use tabpfn_v2::internals::{randn, ZipArchive};
use tabpfn_v2::{ErrorKind, TabPfnModel};

fn data_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/model")
}

fn tiny_bytes() -> Vec<u8> {
    std::fs::read(data_dir().join("tiny.ckpt")).expect("tests/golden/model/tiny.ckpt")
}

fn parse_floats(line: &str) -> Vec<f32> {
    line.split_whitespace().map(|t| t.parse::<f32>().unwrap_or_else(|_| panic!("bad number {t}"))).collect()
}

struct Case {
    n_train: usize,
    n_features: usize,
    x: Vec<f32>,
    y: Vec<f32>,
    logits: Vec<f32>,
    n_out: usize,
}

fn read_case(path: &Path) -> Case {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let dims: Vec<usize> = lines.next().unwrap().split_whitespace().map(|t| t.parse().unwrap()).collect();
    let (n_train, n_test, n_features, n_out) = (dims[0], dims[1], dims[2], dims[3]);
    let x = parse_floats(lines.next().unwrap());
    let y = parse_floats(lines.next().unwrap());
    let logits = parse_floats(lines.next().unwrap());
    assert_eq!(x.len(), (n_train + n_test) * n_features);
    assert_eq!(y.len(), n_train);
    assert_eq!(logits.len(), n_test * n_out);
    Case { n_train, n_features, x, y, logits, n_out }
}

fn check_case(model: &TabPfnModel, path: &Path, tol: f32) {
    let c = read_case(path);
    let split = c.n_train * c.n_features;
    let got = model.forward(&c.x[..split], &c.y, &c.x[split..], c.n_features).unwrap();
    assert_eq!(got.len(), c.logits.len());
    assert_eq!(model.num_buckets(), c.n_out);
    let mut worst = 0f32;
    for (g, w) in got.iter().zip(&c.logits) {
        assert!(g.is_finite(), "{}: non-finite logit", path.display());
        worst = worst.max((g - w).abs());
    }
    assert!(worst <= tol, "{}: max |logit - official| = {worst:e} > {tol:e}", path.display());
    // The check is meaningful: logits vary across test rows and buckets.
    let spread =
        c.logits.iter().cloned().fold(f32::NEG_INFINITY, f32::max) - c.logits.iter().cloned().fold(f32::INFINITY, f32::min);
    assert!(spread > 0.1, "{}: golden logits are degenerate", path.display());
}

#[test]
fn tiny_model_matches_official_logits() {
    let model = TabPfnModel::load(&data_dir().join("tiny.ckpt")).unwrap();
    assert_eq!(model.config.emsize, 32);
    assert_eq!(model.config.nlayers, 2);
    assert_eq!(model.borders().len(), model.num_buckets() + 1);
    let mut n = 0;
    for entry in std::fs::read_dir(data_dir()).unwrap() {
        let p = entry.unwrap().path();
        let name = p.file_name().unwrap().to_string_lossy().to_string();
        if name.starts_with("model_") && name.ends_with(".txt") {
            check_case(&model, &p, 1e-4);
            n += 1;
        }
    }
    assert!(n >= 8, "expected the golden cases, found {n}");
}

#[test]
fn torch_randn_matches_torch() {
    let text = std::fs::read_to_string(data_dir().join("randn.txt")).unwrap();
    let mut lines = text.lines();
    let n: usize = lines.next().unwrap().trim().parse().unwrap();
    for _ in 0..n {
        let dims: Vec<usize> = lines.next().unwrap().split_whitespace().map(|t| t.parse().unwrap()).collect();
        let want = parse_floats(lines.next().unwrap());
        let numel = dims[0] * dims[1];
        let got = randn(0, numel);
        assert_eq!(want.len(), numel);
        let worst = got.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
        let tol = if numel < 16 { 0.0 } else { 1e-5 };
        assert!(worst <= tol, "randn({dims:?}): max error {worst:e}");
    }
}

// ---------------------------------------------------------------- archive surgery

fn tiny_entries() -> Vec<(String, Vec<u8>)> {
    let bytes = tiny_bytes();
    let z = ZipArchive::new(&bytes).unwrap();
    z.names().iter().map(|n| (n.clone(), z.get(n).unwrap().to_vec())).collect()
}

fn with_prefix(prefix: &str) -> Vec<u8> {
    let entries: Vec<(String, Vec<u8>)> = tiny_entries()
        .into_iter()
        .map(|(n, d)| {
            let rest = n.split_once('/').map(|(_, r)| r.to_owned()).unwrap_or(n);
            (format!("{prefix}{rest}"), d)
        })
        .collect();
    write_zip(&entries)
}

fn replace_pkl(f: impl Fn(&[u8]) -> Vec<u8>) -> Vec<u8> {
    let entries: Vec<(String, Vec<u8>)> =
        tiny_entries().into_iter().map(|(n, d)| if n.ends_with("data.pkl") { (n, f(&d)) } else { (n, d) }).collect();
    write_zip(&entries)
}

fn expect_corrupt(bytes: &[u8], needle: &str) {
    match TabPfnModel::from_bytes(bytes) {
        Ok(_) => panic!("hostile checkpoint accepted (expected error containing '{needle}')"),
        Err(e) => {
            assert_eq!(e.kind(), ErrorKind::Corrupt, "{e}");
            assert!(e.message().contains(needle), "error '{}' does not mention '{needle}'", e.message());
        }
    }
}

/// Logits of the tiny model on a fixed small problem.
fn probe(model: &TabPfnModel) -> Vec<f32> {
    let x: Vec<f32> = (0..9 * 3).map(|i| ((i * 7 % 11) as f32 - 5.0) * 0.3).collect();
    let y = [0.5f32, -1.0, 2.0, 0.1, 0.0, 1.5];
    model.forward(&x[..18], &y, &x[18..], 3).unwrap()
}

#[test]
fn weights_found_regardless_of_archive_prefix() {
    let reference = probe(&TabPfnModel::from_bytes(&tiny_bytes()).unwrap());
    for prefix in ["", "archive/", "tabpfn-v2-regressor/", "a/b/c-d.e/"] {
        let m = TabPfnModel::from_bytes(&with_prefix(prefix)).unwrap_or_else(|e| panic!("prefix '{prefix}': {e}"));
        assert_eq!(probe(&m), reference, "prefix '{prefix}'");
    }
}

#[test]
fn loader_reports_missing_and_unreadable_files() {
    let e = TabPfnModel::load(Path::new("/nonexistent/dir/tabpfn.ckpt")).err().unwrap();
    assert_eq!(e.kind(), ErrorKind::NotFound);
    let e = TabPfnModel::load(&data_dir()).err().unwrap(); // a directory
    assert_eq!(e.kind(), ErrorKind::Io);
}

#[test]
fn loader_refuses_truncated_files() {
    let bytes = tiny_bytes();
    for len in [0, 10, 21, 100, bytes.len() / 3, bytes.len() / 2, bytes.len() - 23, bytes.len() - 1] {
        let e = TabPfnModel::from_bytes(&bytes[..len]).err().unwrap_or_else(|| panic!("truncation to {len} accepted"));
        assert_eq!(e.kind(), ErrorKind::Corrupt, "{e}");
    }
}

#[test]
fn loader_refuses_wrong_zip_and_corruption() {
    expect_corrupt(b"PK\x03\x04 this is not really a zip file at all, just text........", "end-of-central-directory");
    // A valid zip that is not a torch archive.
    expect_corrupt(&write_zip(&[("hello.txt".into(), b"hi".to_vec())]), "no data.pkl");
    // Flipped byte in a storage -> CRC mismatch.
    let mut bytes = tiny_bytes();
    let z = ZipArchive::new(&bytes).unwrap();
    let name = z.names().iter().find(|n| n.contains("/data/")).unwrap().clone();
    let pos = z.get(&name).unwrap().as_ptr() as usize - bytes.as_ptr() as usize;
    bytes[pos] ^= 0x55;
    expect_corrupt(&bytes, "CRC");
    // Compressed entry.
    let mut bytes = write_zip(&[("x/data.pkl".into(), b"\x80\x02}.".to_vec())]);
    bytes[8] = 8; // local header method
    let cd = bytes.len() - 22 - (46 + 10);
    bytes[cd + 10] = 8; // central directory method
    expect_corrupt(&bytes, "compressed");
}

#[test]
fn loader_refuses_bad_offsets_and_sizes() {
    let good = tiny_bytes();
    let eocd = good.len() - 22;
    // Central directory offset beyond the file.
    let mut b = good.clone();
    b[eocd + 16..eocd + 20].copy_from_slice(&0xFFFF_FFF0u32.to_le_bytes());
    expect_corrupt(&b, "central directory lies outside");
    // torch writes zip64 records: the 0xFFFFFFFF sentinel sends the reader to the zip64
    // record, whose offset is then validated too.
    let mut b = good.clone();
    b[eocd + 16..eocd + 20].copy_from_slice(&u32::MAX.to_le_bytes());
    b[eocd - 12..eocd - 4].copy_from_slice(&u64::MAX.to_le_bytes());
    expect_corrupt(&b, "zip64");
    let mut b = good.clone();
    b[eocd + 16..eocd + 20].copy_from_slice(&((good.len() as u32) - 30).to_le_bytes());
    expect_corrupt(&b, "central directory");
    // Huge entry count.
    let mut b = good.clone();
    b[eocd + 10..eocd + 12].copy_from_slice(&0xFFFEu16.to_le_bytes());
    expect_corrupt(&b, "entries claimed");
    // An entry whose size runs past the end of the file (in the central directory).
    let entries = tiny_entries();
    let mut b = write_zip(&entries);
    let cd_off = u32::from_le_bytes(b[b.len() - 6..b.len() - 2].try_into().unwrap()) as usize;
    b[cd_off + 20..cd_off + 28].copy_from_slice(&[0xF0, 0xFF, 0xFF, 0x7F, 0xF0, 0xFF, 0xFF, 0x7F]);
    expect_corrupt(&b, "outside");
    // A tensor whose storage claims more elements than the entry holds:
    // rewrite the numel of the first persistent id (BININT after the location string 'cpu').
    let b = replace_pkl(|pkl| {
        let mut p = pkl.to_vec();
        let i = p.windows(7).position(|w| w == b"\x03\x00\x00\x00cpu").expect("location 'cpu'") + 7;
        // skip an optional BINPUT/LONG_BINPUT of the string
        let j = match p[i] {
            b'q' => i + 2,
            b'r' => i + 5,
            _ => i,
        };
        match p[j] {
            b'K' => {
                p[j] = b'J';
                p.splice(j + 1..j + 2, 0x7FFF_FFF0u32.to_le_bytes());
            }
            b'M' => {
                p[j] = b'J';
                p.splice(j + 1..j + 3, 0x7FFF_FFF0u32.to_le_bytes());
            }
            b'J' => p[j + 1..j + 5].copy_from_slice(&0x7FFF_FFF0u32.to_le_bytes()),
            other => panic!("unexpected opcode {other:#x} for numel"),
        }
        p
    });
    expect_corrupt(&b, "storage claims");
}

#[test]
fn unpickler_refuses_unknown_globals_and_opcodes() {
    // Classic pickle RCE: GLOBAL os.system + REDUCE.
    let b = replace_pkl(|_| b"\x80\x02cos\nsystem\nq\x00X\x04\x00\x00\x00echoq\x01\x85q\x02Rq\x03.".to_vec());
    expect_corrupt(&b, "'os.system' is not in the allow-list");
    let b = replace_pkl(|_| b"\x80\x02cbuiltins\neval\n.".to_vec());
    expect_corrupt(&b, "builtins.eval");
    // Swap the tensor rebuild function for another torch global inside the real pickle.
    let b = replace_pkl(|pkl| {
        let s = pkl.to_vec();
        let pat = b"torch._utils\n_rebuild_tensor_v2\n";
        let i = s.windows(pat.len()).position(|w| w == pat).expect("rebuild global");
        let mut out = s[..i].to_vec();
        out.extend_from_slice(b"torch._utils\n_rebuild_tensor_zz\n");
        out.extend_from_slice(&s[i + pat.len()..]);
        out
    });
    expect_corrupt(&b, "_rebuild_tensor_zz");
    // Unsupported opcode (INST) and a truncated pickle.
    let b = replace_pkl(|_| b"\x80\x02i__builtin__\nlist\n.".to_vec());
    expect_corrupt(&b, "opcode");
    let b = replace_pkl(|pkl| pkl[..pkl.len() / 2].to_vec());
    expect_corrupt(&b, "pickle");
    // Huge string length claimed.
    let b = replace_pkl(|_| b"\x80\x02X\xff\xff\xff\x7f".to_vec());
    expect_corrupt(&b, "truncated");
    // Self-referencing / deeply nested structures are fine to parse but are not a checkpoint.
    let mut deep = b"\x80\x02K\x01".to_vec();
    deep.extend(std::iter::repeat_n(0x85u8, 200_000));
    deep.push(b'.');
    let b = replace_pkl(|_| deep.clone());
    expect_corrupt(&b, "root object is not a dict");
}

#[test]
fn loader_refuses_wrong_config() {
    let b = replace_pkl(|pkl| {
        let s = pkl.to_vec();
        let pat = b"subspace";
        let i = s.windows(pat.len()).position(|w| w == pat).expect("subspace");
        let mut out = s.clone();
        out[i..i + 8].copy_from_slice(b"learned_");
        out
    });
    expect_corrupt(&b, "feature_positional_embedding");
}

#[test]
fn forward_checks_dimensions() {
    let m = TabPfnModel::from_bytes(&tiny_bytes()).unwrap();
    let e = m.forward(&[1.0; 5], &[1.0, 2.0], &[0.0; 3], 3).err().unwrap();
    assert_eq!(e.kind(), ErrorKind::DimensionMismatch);
    let e = m.forward(&[1.0; 6], &[1.0, 2.0], &[0.0; 4], 3).err().unwrap();
    assert_eq!(e.kind(), ErrorKind::DimensionMismatch);
    let e = m.forward(&[], &[], &[0.0; 3], 3).err().unwrap();
    assert_eq!(e.kind(), ErrorKind::DimensionMismatch);
    assert!(m.forward(&[1.0; 6], &[1.0, 2.0], &[], 3).unwrap().is_empty());
}

/// Enough test rows for two chunks of the forward and many attention / MLP sub-chunks with
/// partial tails: rows at every boundary match the same rows predicted alone.
#[test]
fn many_test_rows_across_chunk_and_sub_chunk_boundaries() {
    let m = TabPfnModel::from_bytes(&tiny_bytes()).unwrap();
    let (f, n_train, n_test) = (4, 10, 3000);
    let x: Vec<f32> = (0..(n_train + n_test) * f).map(|i| ((i * 37 % 101) as f32 - 50.0) * 0.03).collect();
    let y: Vec<f32> = (0..n_train).map(|i| (i as f32 * 0.7).sin()).collect();
    let (xtr, xte) = x.split_at(n_train * f);
    let all = m.forward(xtr, &y, xte, f).unwrap();
    let nb = m.num_buckets();
    assert_eq!(all.len(), n_test * nb);
    for r in [0, 1, 83, 84, 125, 126, 127, 251, 252, 2729, 2730, 2731, 2999] {
        let one = m.forward(xtr, &y, &xte[r * f..(r + 1) * f], f).unwrap();
        for (a, b) in one.iter().zip(&all[r * nb..(r + 1) * nb]) {
            assert!((a - b).abs() < 1e-5, "row {r}: {a} vs {b}");
        }
    }
}

#[test]
fn test_rows_are_independent_and_chunking_does_not_change_results() {
    // Each test row only attends to train rows: predicting rows together or one by one
    // gives the same logits (up to float summation order in the GEMMs).
    let m = TabPfnModel::from_bytes(&tiny_bytes()).unwrap();
    let f = 4;
    let x: Vec<f32> = (0..20 * f).map(|i| ((i * 37 % 23) as f32 - 11.0) * 0.2).collect();
    let y: Vec<f32> = (0..12).map(|i| (i as f32 * 0.7).sin()).collect();
    let all = m.forward(&x[..12 * f], &y, &x[12 * f..], f).unwrap();
    let nb = m.num_buckets();
    for r in 0..8 {
        let one = m.forward(&x[..12 * f], &y, &x[(12 + r) * f..(13 + r) * f], f).unwrap();
        for (a, b) in one.iter().zip(&all[r * nb..(r + 1) * nb]) {
            assert!((a - b).abs() < 1e-5, "row {r}: {a} vs {b}");
        }
    }
}

/// Full-size (E=192, 12 layers, 5000 buckets) random checkpoint, regenerated on demand by
/// `tests/golden/model/generate.py full` (44 MB, not committed). Run with
/// `TABPFN_FULL_DIR=build/tabpfn-full cargo test --release --test tabpfn_model -- --ignored`.
#[test]
#[ignore = "needs the full-size checkpoint from tests/golden/model/generate.py full"]
fn full_model_matches_official_logits() {
    let dir = PathBuf::from(std::env::var("TABPFN_FULL_DIR").unwrap_or_else(|_| "build/tabpfn-full".into()));
    let model = TabPfnModel::load(&dir.join("full.ckpt")).unwrap();
    assert_eq!(model.config.emsize, 192);
    for name in ["full_35f.txt", "full_16f.txt"] {
        check_case(&model, &dir.join(name), 1e-4);
    }
}

#[test]
fn forward_rejects_overflowing_dimensions() {
    let m = TabPfnModel::from_bytes(&tiny_bytes()).unwrap();
    let e = m.forward(&[1.0; 6], &[1.0, 2.0], &[0.0; 3], usize::MAX / 2 + 1).err().unwrap();
    assert_eq!(e.kind(), ErrorKind::DimensionMismatch);
}
