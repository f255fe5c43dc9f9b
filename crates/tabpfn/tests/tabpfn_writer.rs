//! The checkpoint writer (`tabpfn_v2::writer`): re-writing the official-format tiny.ckpt
//! (made by tests/golden/model/generate.py with the official code) gives the same config,
//! bit-identical tensors and bit-identical forwards; the layout is torch's; what the writer
//! produces is accepted by our bounded loader only as intended.

use std::path::{Path, PathBuf};
use tabpfn_v2::internals::ZipArchive;
use tabpfn_v2::writer::{state_dict_shapes, to_bytes, NamedTensor};
use tabpfn_v2::{read_checkpoint, CheckpointConfig, ConfigValue, ErrorKind, TabPfnModel};

fn golden(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden").join(rel)
}

fn read(rel: &str) -> Vec<u8> {
    std::fs::read(golden(rel)).unwrap_or_else(|e| panic!("{rel}: {e}"))
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// A deterministic probe problem: 18 train rows, 7 test rows, 3 features, with a NaN.
fn probe(m: &TabPfnModel) -> Vec<f32> {
    let mut x: Vec<f32> = (0..25 * 3).map(|i| ((i * 37 % 23) as f32 - 11.0) * 0.3).collect();
    x[5] = f32::NAN;
    let y: Vec<f32> = (0..18).map(|i| (i as f32 * 0.7).sin()).collect();
    m.forward(&x[..18 * 3], &y, &x[18 * 3..], 3).unwrap()
}

fn same_tensors(a: &[NamedTensor], b: &[NamedTensor]) {
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(b) {
        assert_eq!(x.0, y.0);
        assert_eq!(x.1, y.1, "{}", x.0);
        assert_eq!(bits(&x.2), bits(&y.2), "{}", x.0);
    }
}

#[test]
fn rewrite_of_official_checkpoints_is_faithful() {
    for rel in ["model/tiny.ckpt", "regressor/tiny_reg.ckpt"] {
        let src = read(rel);
        let (cfg, tensors) = read_checkpoint(&src).unwrap();
        assert!(tensors.iter().any(|t| t.0 == "criterion.borders") && tensors.iter().any(|t| t.0 == "criterion.losses_per_bucket"));
        let out = to_bytes(&cfg, &tensors).unwrap();
        let (cfg2, tensors2) = read_checkpoint(&out).unwrap();
        assert_eq!(cfg, cfg2, "{rel}: config round trip");
        same_tensors(&tensors, &tensors2);
        let (a, b) = (TabPfnModel::from_bytes(&src).unwrap(), TabPfnModel::from_bytes(&out).unwrap());
        assert_eq!(a.config, b.config);
        assert_eq!(bits(a.borders()), bits(b.borders()));
        let (pa, pb) = (probe(&a), probe(&b));
        assert!(!pa.is_empty() && pa.iter().all(|v| v.is_finite()));
        assert_eq!(bits(&pa), bits(&pb), "{rel}: forward of the re-written checkpoint");
        // deterministic
        assert_eq!(out, to_bytes(&cfg, &tensors).unwrap());
        eprintln!("{rel}: {} -> {} bytes, {} tensors, {} config keys, forward bit-identical", src.len(), out.len(), tensors.len(), cfg.entries.len());
    }
}

/// The golden forward cases of tabpfn_model.rs through the re-written tiny.ckpt: bit-identical to
/// the forward of the original file.
#[test]
fn rewrite_forward_bit_identical_on_golden_cases() {
    let src = read("model/tiny.ckpt");
    let (cfg, tensors) = read_checkpoint(&src).unwrap();
    let (a, b) = (TabPfnModel::from_bytes(&src).unwrap(), TabPfnModel::from_bytes(&to_bytes(&cfg, &tensors).unwrap()).unwrap());
    let mut n = 0;
    for entry in std::fs::read_dir(golden("model")).unwrap() {
        let p = entry.unwrap().path();
        let name = p.file_name().unwrap().to_string_lossy().to_string();
        if !name.starts_with("model_") {
            continue;
        }
        let text = std::fs::read_to_string(&p).unwrap();
        let mut lines = text.lines();
        let dims: Vec<usize> = lines.next().unwrap().split_whitespace().map(|t| t.parse().unwrap()).collect();
        let f = |l: &str| -> Vec<f32> { l.split_whitespace().map(|t| t.parse::<f32>().unwrap()).collect() };
        let (x, y) = (f(lines.next().unwrap()), f(lines.next().unwrap()));
        let split = dims[0] * dims[2];
        let (la, lb) = (a.forward(&x[..split], &y, &x[split..], dims[2]).unwrap(), b.forward(&x[..split], &y, &x[split..], dims[2]).unwrap());
        assert_eq!(bits(&la), bits(&lb), "{name}");
        n += 1;
    }
    assert!(n >= 5, "golden cases found: {n}");
}

#[test]
fn layout_is_torch_s() {
    let (cfg, tensors) = read_checkpoint(&read("model/tiny.ckpt")).unwrap();
    let out = to_bytes(&cfg, &tensors).unwrap();
    let z = ZipArchive::new(&out).unwrap();
    let mut want: Vec<String> =
        ["data.pkl", ".format_version", ".storage_alignment", "byteorder"].iter().map(|s| format!("archive/{s}")).collect();
    want.extend((0..tensors.len()).map(|k| format!("archive/data/{k}")));
    want.push("archive/version".into());
    want.push("archive/.data/serialization_id".into());
    assert_eq!(z.names(), want.as_slice());
    for n in z.names() {
        let e = z.get(n).unwrap();
        assert_eq!((e.as_ptr() as usize - out.as_ptr() as usize) % 64, 0, "{n} is not 64-byte aligned");
    }
    assert_eq!(z.get("archive/version").unwrap(), b"3\n");
    assert_eq!(z.get("archive/byteorder").unwrap(), b"little");
    assert_eq!(z.get("archive/.data/serialization_id").unwrap().len(), 40);
    // local headers as torch writes them: version 0, flags 0x0808 (data descriptor, UTF-8)
    assert_eq!(&out[..8], &[0x50, 0x4b, 0x03, 0x04, 0, 0, 0x08, 0x08]);
    // the file name decides the archive prefix, as torch.save does
    let dir = std::env::temp_dir().join(format!("tabpfn_writer_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("my model.ckpt");
    tabpfn_v2::write_checkpoint(&p, &cfg, &tensors).unwrap();
    let bytes = std::fs::read(&p).unwrap();
    assert!(ZipArchive::new(&bytes).unwrap().names().contains(&"my_model/data.pkl".to_string()));
    assert_eq!(bits(TabPfnModel::load(&p).unwrap().borders()), bits(TabPfnModel::from_bytes(&out).unwrap().borders()));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn official_config_and_state_dict_shapes() {
    let (cfg, tensors) = read_checkpoint(&read("model/tiny.ckpt")).unwrap();
    let m = TabPfnModel::from_bytes(&read("model/tiny.ckpt")).unwrap();
    // tiny.ckpt is dataclasses.asdict(ModelConfig(max_num_classes=0, emsize=32, ...)): same keys,
    // order, values and Python types
    assert_eq!(CheckpointConfig::for_model(&m.config), cfg);
    let shapes: Vec<(String, Vec<usize>)> = tensors.iter().map(|t| (t.0.clone(), t.1.clone())).collect();
    assert_eq!(state_dict_shapes(&m.config), shapes);
}

fn tiny() -> (CheckpointConfig, Vec<NamedTensor>) {
    read_checkpoint(&read("model/tiny.ckpt")).unwrap()
}

#[test]
fn writer_refuses_bad_tensors_and_adds_losses_per_bucket() {
    let (cfg, tensors) = tiny();
    let err = |t: &[NamedTensor]| to_bytes(&cfg, t).unwrap_err();
    let no_borders: Vec<NamedTensor> = tensors.iter().filter(|t| t.0 != "criterion.borders").cloned().collect();
    let e = err(&no_borders);
    assert_eq!(e.kind(), ErrorKind::InvalidArgument);
    assert!(e.message().contains("criterion.borders"), "{}", e.message());
    let mut bad_shape = tensors.clone();
    bad_shape[0].1 = vec![3, 3];
    assert!(err(&bad_shape).message().contains("does not hold"));
    let mut dup = tensors.clone();
    dup.push(dup[1].clone());
    assert!(err(&dup).message().contains("repeated"));
    // without losses_per_bucket: zeros are added (the official loader loads the criterion strictly)
    let no_lpb: Vec<NamedTensor> = tensors.iter().filter(|t| t.0 != "criterion.losses_per_bucket").cloned().collect();
    let (_, back) = read_checkpoint(&to_bytes(&cfg, &no_lpb).unwrap()).unwrap();
    let lpb = back.iter().find(|t| t.0 == "criterion.losses_per_bucket").unwrap();
    assert_eq!((lpb.1.clone(), lpb.2.clone()), (vec![24], vec![0.0; 24]));
}

#[test]
fn config_values_round_trip() {
    let (mut cfg, tensors) = tiny();
    let extra = ConfigValue::Dict(vec![
        ("neg".into(), ConfigValue::Int(-5)),
        ("i16".into(), ConfigValue::Int(40_000)),
        ("i32".into(), ConfigValue::Int(-2_000_000_000)),
        ("big".into(), ConfigValue::Int(1 << 40)),
        ("min".into(), ConfigValue::Int(i64::MIN)),
        ("max".into(), ConfigValue::Int(i64::MAX)),
        ("f".into(), ConfigValue::Float(-1.5e300)),
        ("l".into(), ConfigValue::List(vec![ConfigValue::None, ConfigValue::Bool(true), ConfigValue::Str("full".into())])),
        ("one".into(), ConfigValue::List(vec![ConfigValue::Int(1)])),
        ("empty".into(), ConfigValue::List(vec![])),
        ("unicode".into(), ConfigValue::Str("µ-€".into())),
    ]);
    cfg.set("extra_unused_key", extra);
    // more than one SETITEMS / APPENDS batch
    cfg.set("long", ConfigValue::List((0..2500).map(ConfigValue::Int).collect()));
    let out = to_bytes(&cfg, &tensors).unwrap();
    assert_eq!(read_checkpoint(&out).unwrap().0, cfg);
    // unknown keys are ignored by the model loader, as by the official parse_config
    assert_eq!(bits(&probe(&TabPfnModel::from_bytes(&out).unwrap())), bits(&probe(&TabPfnModel::from_bytes(&read("model/tiny.ckpt")).unwrap())));
}

/// What we write goes through the same bounded loader: a config or tensor set the model does not
/// support is refused (Corrupt, with a message), corruption is detected, deep nesting is bounded.
#[test]
fn written_files_are_accepted_only_as_intended() {
    let (cfg, tensors) = tiny();
    let refuse = |cfg: &CheckpointConfig, t: &[NamedTensor], needle: &str| {
        let e = TabPfnModel::from_bytes(&to_bytes(cfg, t).unwrap()).err().expect("must be refused");
        assert_eq!(e.kind(), ErrorKind::Corrupt);
        assert!(e.message().contains(needle), "{needle}: {}", e.message());
    };
    let mut c = cfg.clone();
    c.set("max_num_classes", ConfigValue::Int(10));
    refuse(&c, &tensors, "classifier");
    let mut c = cfg.clone();
    c.set("emsize", ConfigValue::Str("32".into()));
    refuse(&c, &tensors, "expected an int");
    let mut c = cfg.clone();
    c.set("nlayers", ConfigValue::Int(3));
    refuse(&c, &tensors, "has no 'transformer_encoder.layers.2");
    let mut c = cfg.clone();
    c.set("nlayers", ConfigValue::Int(1));
    refuse(&c, &tensors, "is nlayers right");
    let mut c = cfg.clone();
    c.set("num_buckets", ConfigValue::Int(23));
    refuse(&c, &tensors, "shape");
    let mut t = tensors.clone();
    let b = t.iter_mut().find(|t| t.0 == "criterion.borders").unwrap();
    b.2.swap(3, 4);
    refuse(&cfg, &t, "strictly increasing");
    let mut t = tensors.clone();
    t[0].2[0] = f32::NAN; // a NaN weight would make every prediction NaN: refused at load
    let e = TabPfnModel::from_bytes(&to_bytes(&cfg, &t).unwrap()).err().expect("refused");
    assert!(e.message().contains(&t[0].0) && e.message().contains("finite"), "{}", e.message());
    let mut t = tensors.clone();
    t[1].2[0] = 3e38; // finite, but it overflows f32 in the first product
    assert!(TabPfnModel::from_bytes(&to_bytes(&cfg, &t).unwrap()).is_err());
    // corruption of a written file: CRC and truncation
    let out = to_bytes(&cfg, &tensors).unwrap();
    let z = ZipArchive::new(&out).unwrap();
    let at = z.get("archive/data/3").unwrap().as_ptr() as usize - out.as_ptr() as usize;
    let mut bad = out.clone();
    bad[at + 5] ^= 1;
    assert!(TabPfnModel::from_bytes(&bad).err().unwrap().message().contains("CRC"));
    for cut in [10, out.len() / 2, out.len() - 1] {
        assert_eq!(TabPfnModel::from_bytes(&out[..cut]).err().unwrap().kind(), ErrorKind::Corrupt, "cut {cut}");
    }
    // a deeply nested config value: written, refused by the raw reader with a bound
    let mut deep = ConfigValue::Int(0);
    for _ in 0..40 {
        deep = ConfigValue::List(vec![deep]);
    }
    let mut c = cfg.clone();
    c.set("deep", deep);
    let e = read_checkpoint(&to_bytes(&c, &tensors).unwrap()).unwrap_err();
    assert!(e.message().contains("nested deeper"), "{}", e.message());
}
