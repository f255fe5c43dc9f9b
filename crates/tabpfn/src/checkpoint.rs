//! Reader for `torch.save` zip archives (the TabPFN `.ckpt` format).
//!
//! A torch archive is a zip file whose entries are all *stored* (no compression):
//! `<prefix>/data.pkl` (the pickled object graph), `<prefix>/data/<key>` (raw
//! little-endian storages), `<prefix>/byteorder`, `<prefix>/version`, ... The prefix
//! is whatever the writer chose (the file stem for `torch.save`), so it is discovered
//! from the location of `data.pkl`, never hard-coded.
//!
//! This is a small zip reader of our own rather than the `zip` crate: torch only writes
//! stored entries, so no decompressor is needed, and owning the ~150 lines lets every
//! size and offset be validated against the real buffer before anything is sliced or
//! allocated (hostile central directories, overlapping or out-of-range entries, zip64
//! fields) and every entry's CRC-32 be checked. All entries are borrowed from the one
//! in-memory file buffer; nothing is allocated from a size the file claims.

use super::pickle::{self, DType, Id, Node, Pickle, TensorRef};
use crate::error::{Error, Result};
use std::collections::HashMap;

fn bad(msg: impl std::fmt::Display) -> Error {
    Error::corrupt(format!("checkpoint archive: {msg}"))
}

fn field(b: &[u8], at: usize, n: usize) -> Option<&[u8]> {
    b.get(at..at.checked_add(n)?)
}
fn rd16(b: &[u8], at: usize) -> Result<u16> {
    field(b, at, 2).map(|s| u16::from_le_bytes([s[0], s[1]])).ok_or_else(|| bad("truncated record"))
}
fn rd32(b: &[u8], at: usize) -> Result<u32> {
    field(b, at, 4).map(|s| u32::from_le_bytes(s.try_into().unwrap())).ok_or_else(|| bad("truncated record"))
}
fn rd64(b: &[u8], at: usize) -> Result<u64> {
    field(b, at, 8).map(|s| u64::from_le_bytes(s.try_into().unwrap())).ok_or_else(|| bad("truncated record"))
}

fn to_usize(v: u64, what: &str) -> Result<usize> {
    usize::try_from(v).map_err(|_| bad(format!("{what} {v} does not fit in memory")))
}

/// A parsed zip archive: entry name -> byte range of the (stored) entry data.
pub struct ZipArchive<'a> {
    data: &'a [u8],
    entries: HashMap<String, (usize, usize)>,
    names: Vec<String>,
}

impl<'a> ZipArchive<'a> {
    /// Parses the central directory of `data`. Every entry must be stored (method 0);
    /// every entry's range is checked to lie inside `data` and its CRC-32 is verified.
    ///
    /// Counterpart: the zip reader behind `torch.load`, `torch._C.PyTorchFileReader`, i.e. the C++
    /// `caffe2::serialize::PyTorchStreamReader` constructor (central-directory parse) (torch 2.x, CPU).
    pub fn new(data: &'a [u8]) -> Result<Self> {
        const EOCD: u32 = 0x0605_4b50;
        if data.len() < 22 {
            return Err(bad(format!("file is {} bytes, too small to be a zip archive", data.len())));
        }
        // End of central directory: within the last 22 + 65535 bytes.
        let lo = data.len().saturating_sub(22 + 65535);
        let eocd = (lo..=data.len() - 22)
            .rev()
            .find(|&i| rd32(data, i).ok() == Some(EOCD))
            .ok_or_else(|| bad("no zip end-of-central-directory record (not a torch.save file?)"))?;
        let mut count = rd16(data, eocd + 10)? as u64;
        let mut cd_size = rd32(data, eocd + 12)? as u64;
        let mut cd_off = rd32(data, eocd + 16)? as u64;
        if count == 0xFFFF || cd_size == 0xFFFF_FFFF || cd_off == 0xFFFF_FFFF {
            // zip64: locator right before the EOCD points at the zip64 EOCD record.
            let loc = eocd.checked_sub(20).ok_or_else(|| bad("zip64 locator missing"))?;
            if rd32(data, loc)? != 0x0706_4b50 {
                return Err(bad("zip64 end-of-central-directory locator missing"));
            }
            let z = to_usize(rd64(data, loc + 8)?, "zip64 record offset")?;
            if rd32(data, z).ok() != Some(0x0606_4b50) {
                return Err(bad("bad zip64 end-of-central-directory record"));
            }
            let z = z.checked_add(32).ok_or_else(|| bad("bad zip64 record offset"))?;
            count = rd64(data, z)?;
            cd_size = rd64(data, z + 8)?;
            cd_off = rd64(data, z + 16)?;
        }
        let cd_off = to_usize(cd_off, "central directory offset")?;
        let cd_size = to_usize(cd_size, "central directory size")?;
        let cd_end = cd_off
            .checked_add(cd_size)
            .filter(|&e| e <= data.len())
            .ok_or_else(|| bad("central directory lies outside the file"))?;
        // Each central directory record is at least 46 bytes: bound the count by the size.
        if count > (cd_size / 46) as u64 {
            return Err(bad(format!("{count} entries claimed but the central directory holds at most {}", cd_size / 46)));
        }
        let mut entries = HashMap::new();
        let mut names = Vec::new();
        let mut p = cd_off;
        for _ in 0..count {
            if p + 46 > cd_end || rd32(data, p)? != 0x0201_4b50 {
                return Err(bad("bad central directory record"));
            }
            let method = rd16(data, p + 10)?;
            let crc = rd32(data, p + 16)?;
            let mut csize = rd32(data, p + 20)? as u64;
            let mut usize_ = rd32(data, p + 24)? as u64;
            let nlen = rd16(data, p + 28)? as usize;
            let xlen = rd16(data, p + 30)? as usize;
            let clen = rd16(data, p + 32)? as usize;
            let mut lho = rd32(data, p + 42)? as u64;
            let name_end = p + 46 + nlen;
            let rec_end = name_end + xlen + clen;
            if rec_end > cd_end {
                return Err(bad("central directory record overruns the directory"));
            }
            let name = std::str::from_utf8(&data[p + 46..name_end])
                .map_err(|_| bad("entry name is not UTF-8"))?
                .to_owned();
            // zip64 extended information extra field.
            let mut x = name_end;
            while x + 4 <= name_end + xlen {
                let id = rd16(data, x)?;
                let sz = rd16(data, x + 2)? as usize;
                let body = x + 4;
                if body + sz > name_end + xlen {
                    return Err(bad(format!("entry '{name}': extra field overruns the record")));
                }
                if id == 0x0001 {
                    let mut q = body;
                    let mut next = |field: &mut u64| -> Result<()> {
                        if *field == 0xFFFF_FFFF {
                            if q + 8 > body + sz {
                                return Err(bad(format!("entry '{name}': short zip64 extra field")));
                            }
                            *field = rd64(data, q)?;
                            q += 8;
                        }
                        Ok(())
                    };
                    next(&mut usize_)?;
                    next(&mut csize)?;
                    next(&mut lho)?;
                }
                x = body + sz;
            }
            if method != 0 {
                return Err(bad(format!("entry '{name}' is compressed (method {method}); torch archives store entries uncompressed")));
            }
            if csize != usize_ {
                return Err(bad(format!("entry '{name}': stored size {csize} != uncompressed size {usize_}")));
            }
            let lho = to_usize(lho, "local header offset")?;
            if rd32(data, lho).ok() != Some(0x0403_4b50) {
                return Err(bad(format!("entry '{name}': bad local header at offset {lho}")));
            }
            let lnlen = rd16(data, lho + 26)? as usize;
            let lxlen = rd16(data, lho + 28)? as usize;
            let start = lho
                .checked_add(30 + lnlen + lxlen)
                .ok_or_else(|| bad(format!("entry '{name}': local header offset out of range")))?;
            let len = to_usize(csize, "entry size")?;
            let end = start
                .checked_add(len)
                .filter(|&e| e <= data.len())
                .ok_or_else(|| bad(format!("entry '{name}' ({len} bytes at {start}) lies outside the {}-byte file", data.len())))?;
            if crc32fast::hash(&data[start..end]) != crc {
                return Err(bad(format!("entry '{name}': CRC-32 mismatch (file corrupt)")));
            }
            if entries.insert(name.clone(), (start, len)).is_some() {
                return Err(bad(format!("duplicate entry '{name}'")));
            }
            names.push(name);
            p = rec_end;
        }
        Ok(ZipArchive { data, entries, names })
    }

    /// Entry names in central-directory order.
    ///
    /// Counterpart: `caffe2::serialize::PyTorchStreamReader::getAllRecords` (torch 2.x, CPU).
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// The bytes of entry `name`.
    ///
    /// Counterpart: `caffe2::serialize::PyTorchStreamReader::getRecord` (torch 2.x, CPU).
    pub fn get(&self, name: &str) -> Option<&'a [u8]> {
        self.entries.get(name).map(|&(s, l)| &self.data[s..s + l])
    }
}

/// A loaded torch checkpoint: the unpickled object graph plus access to its storages.
pub struct Checkpoint<'a> {
    pub archive: ZipArchive<'a>,
    /// Archive prefix including the trailing `/` (may be empty).
    pub prefix: String,
    pub pickle: Pickle,
}

impl<'a> Checkpoint<'a> {
    /// Parses the archive in `data`, finds `<prefix>/data.pkl` and unpickles it.
    ///
    /// Port of `torch.load(path, map_location="cpu")` as `tabpfn.model_loading.load_model` calls it (tabpfn
    /// 2.2.1): the zip branch `torch.serialization._load` (record prefix, `byteorder` check, `data.pkl`
    /// unpickled) (torch 2.x, CPU).
    pub fn parse(data: &'a [u8]) -> Result<Self> {
        let archive = ZipArchive::new(data)?;
        let pkls: Vec<&String> = archive
            .names()
            .iter()
            .filter(|n| n.as_str() == "data.pkl" || n.ends_with("/data.pkl"))
            .collect();
        let pkl = match pkls.as_slice() {
            [one] => (*one).clone(),
            [] => return Err(bad("no data.pkl entry (not a torch.save archive)")),
            _ => return Err(bad(format!("{} data.pkl entries; expected exactly one", pkls.len()))),
        };
        let prefix = pkl[..pkl.len() - "data.pkl".len()].to_owned();
        if let Some(order) = archive.get(&format!("{prefix}byteorder")) {
            if order.trim_ascii() != b"little" {
                return Err(bad(format!(
                    "byteorder '{}' is not supported (only little-endian)",
                    String::from_utf8_lossy(order)
                )));
            }
        }
        let pickle = pickle::unpickle(archive.get(&pkl).expect("entry listed"))?;
        Ok(Checkpoint { archive, prefix, pickle })
    }

    /// Copies the elements of a float32 tensor into a new row-major (contiguous) vector,
    /// after checking the dtype and that every addressed element lies in the storage.
    ///
    /// Reproduces `torch._utils._rebuild_tensor_v2` (a strided view on a float32 storage loaded by
    /// `torch.serialization._load`'s `load_tensor`) followed by `torch.Tensor.contiguous` (torch 2.x, CPU).
    pub fn tensor_f32(&self, t: &TensorRef, what: &str) -> Result<Vec<f32>> {
        if t.storage.dtype != DType::F32 {
            return Err(Error::corrupt(format!("tensor '{what}' has dtype {:?}; float32 expected", t.storage.dtype)));
        }
        let entry = format!("{}data/{}", self.prefix, t.storage.key);
        let bytes = self
            .archive
            .get(&entry)
            .ok_or_else(|| Error::corrupt(format!("tensor '{what}': storage entry '{entry}' missing from the archive")))?;
        let avail = (bytes.len() / 4) as u64;
        if t.storage.numel > avail {
            return Err(Error::corrupt(format!(
                "tensor '{what}': storage claims {} elements but entry '{entry}' holds {avail}",
                t.storage.numel
            )));
        }
        // numel and the largest addressed element, with overflow checks.
        let mut numel: u64 = 1;
        let mut last: u64 = t.offset;
        for (&s, &st) in t.size.iter().zip(&t.stride) {
            numel = numel.checked_mul(s).ok_or_else(|| Error::corrupt(format!("tensor '{what}': size overflows")))?;
            if s > 0 {
                last = (s - 1)
                    .checked_mul(st)
                    .and_then(|v| v.checked_add(last))
                    .ok_or_else(|| Error::corrupt(format!("tensor '{what}': stride overflows")))?;
            }
        }
        if numel == 0 {
            return Ok(Vec::new());
        }
        // No view may claim more elements than the bytes behind it: a zero-stride (broadcast)
        // tensor of 2^24 buckets on a 120 kB storage would otherwise be materialized into
        // gigabytes. TabPFN checkpoints hold no broadcast tensors.
        if numel > t.storage.numel {
            return Err(Error::corrupt(format!(
                "tensor '{what}': {numel} elements (size {:?}, stride {:?}) over a storage of {} (a broadcast view, \
                 refused)",
                t.size, t.stride, t.storage.numel
            )));
        }
        if last >= t.storage.numel {
            return Err(Error::corrupt(format!(
                "tensor '{what}': view (offset {}, size {:?}, stride {:?}) exceeds its storage of {} elements",
                t.offset, t.size, t.stride, t.storage.numel
            )));
        }
        let get = |i: u64| {
            let i = i as usize * 4;
            f32::from_le_bytes([bytes[i], bytes[i + 1], bytes[i + 2], bytes[i + 3]])
        };
        let n = numel as usize; // <= storage elements (checked), so it fits
        let mut contiguous = true;
        let mut expect = 1u64;
        for (&s, &st) in t.size.iter().zip(&t.stride).rev() {
            if s != 1 && st != expect {
                contiguous = false;
            }
            expect *= s;
        }
        if contiguous {
            let start = t.offset as usize * 4;
            let v: Vec<f32> =
                bytes[start..start + n * 4].chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
            return finite_weights(v, what);
        }
        let mut out = Vec::with_capacity(n);
        let nd = t.size.len();
        let mut idx = vec![0u64; nd];
        for _ in 0..n {
            let off: u64 = t.offset + idx.iter().zip(&t.stride).map(|(i, s)| i * s).sum::<u64>();
            out.push(get(off));
            for d in (0..nd).rev() {
                idx[d] += 1;
                if idx[d] < t.size[d] {
                    break;
                }
                idx[d] = 0;
            }
        }
        finite_weights(out, what)
    }

    /// The tensor node `id`, or an error naming `what`.
    pub fn tensor_ref(&self, id: Id, what: &str) -> Result<&TensorRef> {
        match self.pickle.node(id) {
            Node::Tensor(t) => Ok(t),
            other => Err(Error::corrupt(format!("'{what}' is a {}, expected a tensor", pickle::kind(other)))),
        }
    }
}

/// Every weight finite and within +-1e30: NaN or infinite weights (or ones large enough to
/// overflow f32 in the first product, e.g. 3e38) would turn every prediction into NaN.
fn finite_weights(v: Vec<f32>, what: &str) -> Result<Vec<f32>> {
    match v.iter().position(|x| !x.is_finite() || x.abs() > 1e30) {
        None => Ok(v),
        Some(i) => Err(Error::corrupt(format!("tensor '{what}': element {i} is {} (weights must be finite, |w| <= 1e30)", v[i]))),
    }
}

#[cfg(test)]
mod tests {
    use super::Checkpoint;
    use crate::pickle::Node;

    /// Issue 15: a valid archive whose pickle gives a small storage a huge view (a zero
    /// stride, as a broadcast, or a stride past its end) is refused before anything of the
    /// view's size is allocated. The views are built on a real tensor of the tiny golden
    /// checkpoint, so only the size and stride differ from a loadable file.
    #[test]
    fn a_view_larger_than_its_storage_is_refused_before_allocating() {
        let bytes = std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/golden/model/tiny.ckpt")).unwrap();
        let ck = Checkpoint::parse(&bytes).unwrap();
        let t = ck.pickle.nodes.iter().find_map(|n| if let Node::Tensor(t) = n { Some(t.clone()) } else { None }).unwrap();
        assert!(ck.tensor_f32(&t, "w").is_ok(), "the unmodified tensor loads");
        // 2^24 buckets on zero stride: 64 MiB if materialized, from a storage of a few floats.
        let mut broadcast = t.clone();
        broadcast.offset = 0;
        broadcast.size = vec![1 << 24];
        broadcast.stride = vec![0];
        let e = ck.tensor_f32(&broadcast, "w").unwrap_err().to_string();
        assert!(e.contains("broadcast view") && e.contains("16777216"), "{e}");
        // The same count in two dimensions, one of them zero-stride.
        let mut two = t.clone();
        two.offset = 0;
        two.size = vec![1 << 12, 1 << 12];
        two.stride = vec![0, 1];
        assert!(ck.tensor_f32(&two, "w").unwrap_err().to_string().contains("broadcast view"));
        // A view within the element count but past the storage's end.
        let mut past = t.clone();
        past.offset = t.storage.numel;
        past.size = vec![1];
        past.stride = vec![1];
        assert!(ck.tensor_f32(&past, "w").unwrap_err().to_string().contains("exceeds its storage"));
        // Sizes whose product overflows u64.
        let mut huge = t.clone();
        huge.size = vec![u64::MAX, 2];
        huge.stride = vec![1, 1];
        assert!(ck.tensor_f32(&huge, "w").unwrap_err().to_string().contains("overflows"));
    }
}
