//! Writer (and raw reader) of the official TabPFN v2 checkpoint format, pure Rust.
//!
//! What `tabpfn.model_loading.load_model` (tabpfn 2.2.1) reads is a `torch.save` archive of
//!
//! ```text
//! {"state_dict": OrderedDict(name -> float32 tensor, ..., "criterion.borders", "criterion.losses_per_bucket"),
//!  "config":     {ModelConfig field -> int | float | bool | str | None | list | dict}}
//! ```
//!
//! (`dataclasses.asdict(ModelConfig)` as `save_tabpfn_model` writes it). This module writes
//! exactly that: a pickle (protocol 2, the opcodes Python's `pickle` emits for these types)
//! whose tensors are `torch._utils._rebuild_tensor_v2` calls on persistent ids
//! `('storage', torch.FloatStorage, key, 'cpu', numel)`, inside a zip laid out as torch 2.x's
//! `PyTorchStreamWriter` lays it out: stored entries `<archive>/data.pkl`, `.format_version`,
//! `.storage_alignment`, `byteorder`, `data/<k>`, `version`, `.data/serialization_id`; each
//! entry's data 64-byte aligned by an `FB` extra field of `Z` padding in its local header,
//! zeroed local CRC/sizes plus a data descriptor (flags 0x0808), a zip64 end record.
//! Everything is loadable by `torch.load(weights_only=True)`.
//!
//! The config is carried as a [`CheckpointConfig`], the raw key -> value list of the file's
//! `config` dict, rather than as [`TabPfnConfig`](crate::TabPfnConfig): the official dict has ~30 keys
//! (dropout, recompute_layer, attention_init_gain, ...) that inference ignores and
//! `TabPfnConfig` therefore does not model, and a faithful re-write (and a checkpoint the official
//! package treats exactly like the source) needs all of them with their Python types.
//! [`CheckpointConfig::for_model`] builds the full official dict for a new model.
//!
//! Not written: the state dict's `_metadata` attribute (module versions; `load_state_dict` works
//! without it) and root keys other than `state_dict` / `config`.

use crate::checkpoint::Checkpoint;
use crate::error::{Error, Result};
use crate::pickle::{kind, Id, Node, Pickle};
use crate::TabPfnConfig;
use std::path::Path;

/// One value of the checkpoint's `config` dict (the Python types `torch.load(weights_only=True)`
/// permits there).
#[derive(Clone, Debug, PartialEq)]
pub enum ConfigValue {
    /// Python `None`.
    None,
    /// `bool`.
    Bool(bool),
    /// `int` (64-bit).
    Int(i64),
    /// `float`.
    Float(f64),
    /// `str`.
    Str(String),
    /// `list` (a `tuple` reads as one; written as a `list`).
    List(Vec<ConfigValue>),
    /// `dict` with string keys, in file order.
    Dict(Vec<(String, ConfigValue)>),
}

/// The checkpoint's `config` dict: keys in file order, values with their Python types.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CheckpointConfig {
    /// The `(key, value)` pairs.
    pub entries: Vec<(String, ConfigValue)>,
}

/// A tensor of the state dict: name, shape, row-major float32 data.
pub type NamedTensor = (String, Vec<usize>, Vec<f32>);

impl CheckpointConfig {
    /// The value of `key` (the last occurrence, as in a Python dict).
    pub fn get(&self, key: &str) -> Option<&ConfigValue> {
        self.entries.iter().rev().find(|(k, _)| k == key).map(|(_, v)| v)
    }

    /// Sets `key` (replacing it in place, or appending it).
    pub fn set(&mut self, key: &str, value: ConfigValue) {
        match self.entries.iter_mut().find(|(k, _)| k == key) {
            Some(e) => e.1 = value,
            None => self.entries.push((key.to_owned(), value)),
        }
    }

    /// The full config dict the official code writes for a regressor of architecture `c`:
    /// `dataclasses.asdict(tabpfn.architectures.base.config.ModelConfig(max_num_classes=0, ...))`
    /// (tabpfn 2.2.1), keys in its order, every other field at its default.
    pub fn for_model(c: &TabPfnConfig) -> CheckpointConfig {
        use ConfigValue::{Bool as B, Float as F, Int as I};
        let s = |v: &str| ConfigValue::Str(v.to_owned());
        let i = |v: usize| I(v as i64);
        let entries = vec![
            ("max_num_classes", I(0)),
            ("num_buckets", i(c.num_buckets)),
            ("emsize", i(c.emsize)),
            ("features_per_group", i(c.features_per_group)),
            ("nhead", i(c.nhead)),
            ("remove_duplicate_features", B(false)),
            ("dropout", F(0.0)),
            ("encoder_use_bias", B(false)),
            ("feature_positional_embedding", s("subspace")),
            ("multiquery_item_attention", B(false)),
            ("nan_handling_enabled", B(true)),
            ("nan_handling_y_encoder", B(true)),
            ("nhid_factor", i(c.nhid_factor)),
            ("nlayers", i(c.nlayers)),
            ("normalize_by_used_features", B(true)),
            ("normalize_on_train_only", B(true)),
            ("normalize_to_ranking", B(false)),
            ("normalize_x", B(true)),
            ("recompute_attn", B(false)),
            ("recompute_layer", B(true)),
            ("remove_empty_features", B(true)),
            ("remove_outliers", B(false)),
            ("use_separate_decoder", B(false)),
            ("multiquery_item_attention_for_test_set", B(true)),
            ("attention_init_gain", F(1.0)),
            ("dag_pos_enc_dim", ConfigValue::None),
            ("item_attention_type", s("full")),
            ("feature_attention_type", s("full")),
            ("seed", I(c.seed as i64)),
        ];
        CheckpointConfig { entries: entries.into_iter().map(|(k, v)| (k.to_owned(), v)).collect() }
    }
}

/// The state-dict names and shapes of a v2 regressor of architecture `c`, in the order of the
/// official `PerFeatureTransformer.state_dict()` followed by the criterion's buffers
/// (`criterion.borders`: nb + 1, `criterion.losses_per_bucket`: nb).
pub fn state_dict_shapes(c: &TabPfnConfig) -> Vec<(String, Vec<usize>)> {
    let (e, h, nb, fpg) = (c.emsize, c.nhead, c.num_buckets, c.features_per_group);
    let (d, hid) = (e / h, e * c.nhid_factor);
    let mut v: Vec<(String, Vec<usize>)> = vec![
        ("encoder.5.layer.weight".into(), vec![e, 2 * fpg]),
        ("y_encoder.1.layer.weight".into(), vec![e, 2]),
        ("y_encoder.1.layer.bias".into(), vec![e]),
    ];
    for l in 0..c.nlayers {
        let p = format!("transformer_encoder.layers.{l}.");
        for att in ["self_attn_between_features", "self_attn_between_items"] {
            v.push((format!("{p}{att}._w_out"), vec![h, d, e]));
            v.push((format!("{p}{att}._w_qkv"), vec![3, h, d, e]));
        }
        v.push((format!("{p}mlp.linear1.weight"), vec![hid, e]));
        v.push((format!("{p}mlp.linear2.weight"), vec![e, hid]));
    }
    v.extend([
        ("decoder_dict.standard.0.weight".into(), vec![hid, e]),
        ("decoder_dict.standard.0.bias".into(), vec![hid]),
        ("decoder_dict.standard.2.weight".into(), vec![nb, hid]),
        ("decoder_dict.standard.2.bias".into(), vec![nb]),
        ("feature_positional_embedding_embeddings.weight".into(), vec![e, e / 4]),
        ("feature_positional_embedding_embeddings.bias".into(), vec![e]),
        ("criterion.borders".into(), vec![nb + 1]),
        ("criterion.losses_per_bucket".into(), vec![nb]),
    ]);
    v
}

fn invalid(msg: impl Into<String>) -> Error {
    Error::new(crate::ErrorKind::InvalidArgument, msg)
}

// ---------------------------------------------------------------------------------------------
// Raw reading (the config and every tensor, through the bounded loader)
// ---------------------------------------------------------------------------------------------

/// Largest nesting of lists / dicts accepted in a config value.
const MAX_DEPTH: usize = 32;

fn config_value(p: &Pickle, id: Id, depth: usize) -> Result<ConfigValue> {
    if depth > MAX_DEPTH {
        return Err(Error::corrupt(format!("checkpoint config nested deeper than {MAX_DEPTH} (or cyclic)")));
    }
    Ok(match p.node(id) {
        Node::None => ConfigValue::None,
        Node::Bool(b) => ConfigValue::Bool(*b),
        Node::Int(i) => ConfigValue::Int(*i),
        Node::Float(f) => ConfigValue::Float(*f),
        Node::Str(s) => ConfigValue::Str(s.clone()),
        Node::List(items) | Node::Tuple(items) => {
            ConfigValue::List(items.iter().map(|&i| config_value(p, i, depth + 1)).collect::<Result<_>>()?)
        }
        Node::Dict(pairs) => ConfigValue::Dict(
            pairs
                .iter()
                .map(|&(k, v)| {
                    let k = p.str(k).ok_or_else(|| Error::corrupt("checkpoint config: a dict key is not a str"))?;
                    Ok((k.to_owned(), config_value(p, v, depth + 1)?))
                })
                .collect::<Result<_>>()?,
        ),
        other => return Err(Error::corrupt(format!("checkpoint config holds a {}", kind(other)))),
    })
}

/// Reads a checkpoint's raw `config` dict and every state-dict tensor (float32, made
/// contiguous), in file order, with the same bounded archive reader and allow-list unpickler as
/// [`TabPfnModel::from_bytes`](crate::TabPfnModel::from_bytes). Nothing is checked against an
/// architecture: this is the input of a faithful re-write (`write_checkpoint(read_checkpoint(f))`).
pub fn read_checkpoint(bytes: &[u8]) -> Result<(CheckpointConfig, Vec<NamedTensor>)> {
    let ck = Checkpoint::parse(bytes)?;
    let p = &ck.pickle;
    let cfg = p.get(p.root, "config").ok_or_else(|| Error::corrupt("checkpoint has no 'config'"))?;
    let entries = match config_value(p, cfg, 0)? {
        ConfigValue::Dict(e) => e,
        _ => return Err(Error::corrupt("checkpoint 'config' is not a dict")),
    };
    let sd = p.get(p.root, "state_dict").ok_or_else(|| Error::corrupt("checkpoint has no 'state_dict'"))?;
    let pairs = p.dict(sd).ok_or_else(|| Error::corrupt("checkpoint 'state_dict' is not a dict"))?;
    let mut tensors = Vec::with_capacity(pairs.len());
    for &(k, v) in pairs {
        let name = p.str(k).ok_or_else(|| Error::corrupt("state_dict key is not a string"))?;
        let t = ck.tensor_ref(v, name)?;
        let data = ck.tensor_f32(t, name)?;
        let shape = t.size.iter().map(|&s| s as usize).collect(); // product = data.len() fits
        tensors.push((name.to_owned(), shape, data));
    }
    Ok((CheckpointConfig { entries }, tensors))
}

// ---------------------------------------------------------------------------------------------
// Pickle (protocol 2)
// ---------------------------------------------------------------------------------------------

/// Emits the opcodes CPython's `pickle.Pickler(protocol=2)` emits for these values (memoizing
/// every container and string with BINPUT, re-using the globals and repeated strings by BINGET).
struct PickleWriter {
    out: Vec<u8>,
    memo: std::collections::HashMap<String, u32>,
    next: u32,
}

/// `pickle._BATCHSIZE`: SETITEMS / APPENDS are emitted in batches of this many items.
const BATCH: usize = 1000;

impl PickleWriter {
    fn put(&mut self) {
        let i = self.next;
        self.next += 1;
        if i < 256 {
            self.out.extend_from_slice(&[b'q', i as u8]);
        } else {
            self.out.push(b'r');
            self.out.extend_from_slice(&i.to_le_bytes());
        }
    }
    /// BINGET of a memoized key, true if it was there.
    fn get(&mut self, key: &str) -> bool {
        let Some(&i) = self.memo.get(key) else { return false };
        if i < 256 {
            self.out.extend_from_slice(&[b'h', i as u8]);
        } else {
            self.out.push(b'j');
            self.out.extend_from_slice(&i.to_le_bytes());
        }
        true
    }
    fn remember(&mut self, key: String) {
        self.memo.insert(key, self.next);
        self.put();
    }
    fn str(&mut self, s: &str) {
        let key = format!("s:{s}");
        if self.get(&key) {
            return;
        }
        self.out.push(b'X');
        self.out.extend_from_slice(&(s.len() as u32).to_le_bytes());
        self.out.extend_from_slice(s.as_bytes());
        self.remember(key);
    }
    fn global(&mut self, module: &str, name: &str) {
        let key = format!("g:{module}.{name}");
        if self.get(&key) {
            return;
        }
        self.out.push(b'c');
        self.out.extend_from_slice(format!("{module}\n{name}\n").as_bytes());
        self.remember(key);
    }
    fn int(&mut self, v: i64) {
        if (0..256).contains(&v) {
            self.out.extend_from_slice(&[b'K', v as u8]);
        } else if (0..65536).contains(&v) {
            self.out.push(b'M');
            self.out.extend_from_slice(&(v as u16).to_le_bytes());
        } else if i32::try_from(v).is_ok() {
            self.out.push(b'J');
            self.out.extend_from_slice(&(v as i32).to_le_bytes());
        } else {
            // LONG1: minimal little-endian two's complement (as pickle.encode_long)
            let bytes = v.to_le_bytes();
            let mut n = 8;
            while n > 1 {
                let (last, prev) = (bytes[n - 1], bytes[n - 2]);
                if (last == 0x00 && prev & 0x80 == 0) || (last == 0xff && prev & 0x80 != 0) {
                    n -= 1;
                } else {
                    break;
                }
            }
            self.out.extend_from_slice(&[0x8a, n as u8]);
            self.out.extend_from_slice(&bytes[..n]);
        }
    }
    fn value(&mut self, v: &ConfigValue) {
        match v {
            ConfigValue::None => self.out.push(b'N'),
            ConfigValue::Bool(b) => self.out.push(if *b { 0x88 } else { 0x89 }),
            ConfigValue::Int(i) => self.int(*i),
            ConfigValue::Float(f) => {
                self.out.push(b'G');
                self.out.extend_from_slice(&f.to_be_bytes());
            }
            ConfigValue::Str(s) => self.str(s),
            ConfigValue::List(items) => {
                self.out.push(b']');
                self.put();
                for chunk in items.chunks(BATCH) {
                    if let [one] = chunk {
                        self.value(one);
                        self.out.push(b'a');
                    } else {
                        self.out.push(b'(');
                        chunk.iter().for_each(|x| self.value(x));
                        self.out.push(b'e');
                    }
                }
            }
            ConfigValue::Dict(pairs) => {
                self.out.push(b'}');
                self.put();
                self.items(pairs, |w, v| w.value(v));
            }
        }
    }
    fn items<T>(&mut self, pairs: &[(String, T)], mut f: impl FnMut(&mut Self, &T)) {
        for chunk in pairs.chunks(BATCH) {
            let one = chunk.len() == 1;
            if !one {
                self.out.push(b'(');
            }
            for (k, v) in chunk {
                self.str(k);
                f(self, v);
            }
            self.out.push(if one { b's' } else { b'u' });
        }
    }
    fn tuple_of_ints(&mut self, v: &[usize]) {
        match v.len() {
            0 => self.out.push(b')'),
            n @ 1..=3 => {
                v.iter().for_each(|&x| self.int(x as i64));
                self.out.push(0x84 + n as u8);
            }
            _ => {
                self.out.push(b'(');
                v.iter().for_each(|&x| self.int(x as i64));
                self.out.push(b't');
            }
        }
        self.put();
    }
    fn ordered_dict(&mut self) {
        self.global("collections", "OrderedDict");
        self.out.push(b')');
        self.out.push(b'R');
        self.put();
    }
    /// `torch._utils._rebuild_tensor_v2(storage, 0, size, stride, False, OrderedDict())` on
    /// the persistent id `('storage', torch.FloatStorage, key, 'cpu', numel)`.
    fn tensor(&mut self, key: &str, shape: &[usize]) {
        self.global("torch._utils", "_rebuild_tensor_v2");
        self.out.push(b'(');
        self.out.push(b'(');
        self.str("storage");
        self.global("torch", "FloatStorage");
        // storage keys are unique: never memo-shared
        self.out.push(b'X');
        self.out.extend_from_slice(&(key.len() as u32).to_le_bytes());
        self.out.extend_from_slice(key.as_bytes());
        self.put();
        self.str("cpu");
        self.int(shape.iter().product::<usize>() as i64);
        self.out.push(b't');
        self.put();
        self.out.push(b'Q');
        self.int(0);
        self.tuple_of_ints(shape);
        let mut stride = vec![1usize; shape.len()];
        for d in (0..shape.len().saturating_sub(1)).rev() {
            stride[d] = stride[d + 1] * shape[d + 1];
        }
        self.tuple_of_ints(&stride);
        self.out.push(0x89);
        self.ordered_dict();
        self.out.push(b't');
        self.put();
        self.out.push(b'R');
        self.put();
    }
}

fn pickle_checkpoint(config: &CheckpointConfig, tensors: &[NamedTensor]) -> Vec<u8> {
    let mut w = PickleWriter { out: vec![0x80, 2], memo: Default::default(), next: 0 };
    w.out.push(b'}');
    w.put();
    w.out.push(b'(');
    w.str("state_dict");
    w.ordered_dict();
    let keyed: Vec<(String, (String, &[usize]))> =
        tensors.iter().enumerate().map(|(k, (name, shape, _))| (name.clone(), (k.to_string(), shape.as_slice()))).collect();
    w.items(&keyed, |w, (key, shape)| w.tensor(key, shape));
    w.str("config");
    w.value(&ConfigValue::Dict(config.entries.clone()));
    w.out.push(b'u');
    w.out.push(b'.');
    w.out
}

// ---------------------------------------------------------------------------------------------
// Zip (torch's PyTorchStreamWriter layout)
// ---------------------------------------------------------------------------------------------

/// `caffe2::serialize::kFieldAlignment`.
const ALIGN: usize = 64;

struct ZipWriter {
    out: Vec<u8>,
    central: Vec<u8>,
    count: u16,
}

impl ZipWriter {
    /// A stored entry as `PyTorchStreamWriter::writeRecord` writes it: local header with zeroed
    /// CRC and sizes (flags 0x0808: data descriptor, UTF-8), the `FB` padding extra field that
    /// aligns the data to 64 bytes, the data, the data descriptor; and its central record.
    fn add(&mut self, name: &str, data: &[u8]) -> Result<()> {
        let off = self.out.len();
        if off + data.len() + 4096 >= u32::MAX as usize || data.len() >= u32::MAX as usize {
            return Err(invalid("checkpoint larger than 4 GiB (zip64 entries) is not supported by this writer"));
        }
        let start = off + 30 + name.len() + 4;
        let pad = (ALIGN - start % ALIGN) % ALIGN;
        let crc = crc32fast::hash(data);
        let o = &mut self.out;
        o.extend_from_slice(&0x0403_4b50u32.to_le_bytes());
        o.extend_from_slice(&[0, 0, 0x08, 0x08, 0, 0, 0, 0, 0, 0]); // version, flags, method, time, date
        o.extend_from_slice(&[0; 12]); // crc, sizes: in the data descriptor
        o.extend_from_slice(&(name.len() as u16).to_le_bytes());
        o.extend_from_slice(&((pad + 4) as u16).to_le_bytes());
        o.extend_from_slice(name.as_bytes());
        o.extend_from_slice(b"FB");
        o.extend_from_slice(&(pad as u16).to_le_bytes());
        o.resize(o.len() + pad, b'Z');
        debug_assert_eq!(o.len() % ALIGN, 0);
        o.extend_from_slice(data);
        o.extend_from_slice(&0x0807_4b50u32.to_le_bytes());
        o.extend_from_slice(&crc.to_le_bytes());
        o.extend_from_slice(&(data.len() as u32).to_le_bytes());
        o.extend_from_slice(&(data.len() as u32).to_le_bytes());
        let c = &mut self.central;
        c.extend_from_slice(&0x0201_4b50u32.to_le_bytes());
        c.extend_from_slice(&[0, 0, 0, 0, 0x08, 0x08, 0, 0, 0, 0, 0, 0]); // made by, needed, flags, method, time, date
        c.extend_from_slice(&crc.to_le_bytes());
        c.extend_from_slice(&(data.len() as u32).to_le_bytes());
        c.extend_from_slice(&(data.len() as u32).to_le_bytes());
        c.extend_from_slice(&(name.len() as u16).to_le_bytes());
        c.extend_from_slice(&[0; 12]); // extra, comment, disk, internal and external attributes
        c.extend_from_slice(&(off as u32).to_le_bytes());
        c.extend_from_slice(name.as_bytes());
        self.count = self.count.checked_add(1).filter(|&n| n < 0xFFFF).ok_or_else(|| invalid("too many tensors"))?;
        Ok(())
    }

    /// Central directory, zip64 end record + locator and the end record, as miniz writes them
    /// for torch (`MZ_ZIP_FLAG_WRITE_ZIP64`).
    fn finish(mut self) -> Vec<u8> {
        let cd_off = self.out.len() as u64;
        let cd_len = self.central.len() as u64;
        let n = self.count as u64;
        self.out.extend_from_slice(&self.central);
        let z64 = self.out.len() as u64;
        let o = &mut self.out;
        o.extend_from_slice(&0x0606_4b50u32.to_le_bytes());
        o.extend_from_slice(&44u64.to_le_bytes());
        o.extend_from_slice(&[0x1e, 0x03, 0x2d, 0x00, 0, 0, 0, 0, 0, 0, 0, 0]);
        for v in [n, n, cd_len, cd_off] {
            o.extend_from_slice(&v.to_le_bytes());
        }
        o.extend_from_slice(&0x0706_4b50u32.to_le_bytes());
        o.extend_from_slice(&0u32.to_le_bytes());
        o.extend_from_slice(&z64.to_le_bytes());
        o.extend_from_slice(&1u32.to_le_bytes());
        o.extend_from_slice(&0x0605_4b50u32.to_le_bytes());
        o.extend_from_slice(&[0, 0, 0, 0]);
        o.extend_from_slice(&(n as u16).to_le_bytes());
        o.extend_from_slice(&(n as u16).to_le_bytes());
        o.extend_from_slice(&(cd_len as u32).to_le_bytes());
        o.extend_from_slice(&(cd_off as u32).to_le_bytes());
        o.extend_from_slice(&0u16.to_le_bytes());
        self.out
    }
}

/// Checks the tensors and appends `criterion.losses_per_bucket` (zeros, as a fresh
/// `FullSupportBarDistribution` has) if it is missing: the official loader loads the criterion's
/// buffers strictly, so both `criterion.borders` and `criterion.losses_per_bucket` must be there.
fn complete_tensors(tensors: &[NamedTensor]) -> Result<Vec<NamedTensor>> {
    let mut seen = std::collections::HashSet::new();
    for (name, shape, data) in tensors {
        if name.is_empty() || !seen.insert(name.as_str()) {
            return Err(invalid(format!("tensor name '{name}' is empty or repeated")));
        }
        let n = shape.iter().try_fold(1usize, |a, &s| a.checked_mul(s));
        if n != Some(data.len()) {
            return Err(invalid(format!("tensor '{name}': shape {shape:?} does not hold {} values", data.len())));
        }
    }
    let borders = tensors
        .iter()
        .find(|t| t.0 == "criterion.borders")
        .ok_or_else(|| invalid("no 'criterion.borders' tensor (the bar-distribution borders are part of the checkpoint)"))?;
    if borders.1.len() != 1 || borders.2.len() < 3 {
        return Err(invalid(format!("'criterion.borders' has shape {:?}; a vector of num_buckets + 1 >= 3 expected", borders.1)));
    }
    let mut out = tensors.to_vec();
    if !seen.contains("criterion.losses_per_bucket") {
        let nb = borders.2.len() - 1;
        out.push(("criterion.losses_per_bucket".into(), vec![nb], vec![0.0; nb]));
    }
    Ok(out)
}

/// The checkpoint file as `torch.save({"state_dict": ..., "config": ...}, "<archive>.ckpt")` writes
/// it, archive prefix `archive/` (torch's name for an in-memory file). Tensors are written in the
/// given order as storages `data/0`, `data/1`, ...; `criterion.borders` must be among them,
/// `criterion.losses_per_bucket` is added (zeros) if missing. The `.data/serialization_id` is
/// derived from the content (SHA-256), so the output is deterministic.
pub fn to_bytes(config: &CheckpointConfig, tensors: &[NamedTensor]) -> Result<Vec<u8>> {
    to_bytes_named("archive", config, tensors)
}

fn to_bytes_named(archive: &str, config: &CheckpointConfig, tensors: &[NamedTensor]) -> Result<Vec<u8>> {
    use sha2::Digest;
    let tensors = complete_tensors(tensors)?;
    let pkl = pickle_checkpoint(config, &tensors);
    let mut z = ZipWriter { out: Vec::new(), central: Vec::new(), count: 0 };
    z.add(&format!("{archive}/data.pkl"), &pkl)?;
    z.add(&format!("{archive}/.format_version"), b"1")?;
    z.add(&format!("{archive}/.storage_alignment"), b"64")?;
    z.add(&format!("{archive}/byteorder"), b"little")?;
    let mut sha = sha2::Sha256::new();
    sha.update(&pkl);
    for (k, (_, _, data)) in tensors.iter().enumerate() {
        let bytes: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
        sha.update(&bytes);
        z.add(&format!("{archive}/data/{k}"), &bytes)?;
    }
    z.add(&format!("{archive}/version"), b"3\n")?;
    // torch writes a random 40-digit decimal id; ours comes from the content
    let digest = sha.finalize();
    let id: String = digest.iter().take(20).map(|b| format!("{:02}", b % 100)).collect();
    z.add(&format!("{archive}/.data/serialization_id"), id.as_bytes())?;
    Ok(z.finish())
}

/// Writes [`to_bytes`] to `path`, the archive prefix being the file stem as `torch.save(obj, path)`
/// names it (characters other than `[A-Za-z0-9_.-]` replaced by `_`).
pub fn write_checkpoint(path: &Path, config: &CheckpointConfig, tensors: &[NamedTensor]) -> Result<()> {
    let stem: String = path
        .file_stem()
        .map(|s| s.to_string_lossy().chars().map(|c| if c.is_ascii_alphanumeric() || "_.-".contains(c) { c } else { '_' }).collect())
        .filter(|s: &String| !s.is_empty())
        .unwrap_or_else(|| "archive".to_owned());
    let bytes = to_bytes_named(&stem, config, tensors)?;
    std::fs::write(path, bytes).map_err(|e| Error::io(format!("cannot write checkpoint '{}': {e}", path.display())))
}
