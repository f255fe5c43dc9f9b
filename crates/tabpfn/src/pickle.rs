//! Allow-list unpickler for the `data.pkl` of a `torch.save` archive, in the spirit of
//! `torch.load(weights_only=True)`: only plain Python values (None, bool, int, float, str,
//! tuple, list, dict), `collections.OrderedDict`, tensors rebuilt by
//! `torch._utils._rebuild_tensor_v2` and typed storages referenced by persistent id are
//! accepted. Any other `GLOBAL`, any opcode outside the supported set, and any malformed
//! input is refused with an `ErrorKind::Corrupt` error naming the offending item.
//!
//! Values live in a flat arena ([`Pickle::nodes`]) and containers refer to their children by
//! index, so the memo (`BINPUT`/`BINGET`) shares structure in O(1), self-referencing or
//! deeply nested hostile pickles cannot cause exponential copies, unbounded recursion or
//! recursive drops, and every allocation is bounded by the size of the input.

use crate::error::{Error, Result};
use std::collections::HashMap;

/// Index of a value in [`Pickle::nodes`].
pub type Id = usize;

/// Element type of a torch storage, from the storage class named in the persistent id.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DType {
    F32,
    F64,
    F16,
    BF16,
    I64,
    I32,
    I16,
    I8,
    U8,
    Bool,
}

impl DType {
    /// Counterpart: the legacy storage classes `torch.FloatStorage`, `torch.DoubleStorage`, ... that
    /// `torch.serialization._load` resolves to a dtype (torch 2.x, CPU).
    fn from_storage_class(name: &str) -> Option<DType> {
        Some(match name {
            "FloatStorage" => DType::F32,
            "DoubleStorage" => DType::F64,
            "HalfStorage" => DType::F16,
            "BFloat16Storage" => DType::BF16,
            "LongStorage" => DType::I64,
            "IntStorage" => DType::I32,
            "ShortStorage" => DType::I16,
            "CharStorage" => DType::I8,
            "ByteStorage" => DType::U8,
            "BoolStorage" => DType::Bool,
            _ => return None,
        })
    }
}

/// The allow-listed globals.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Global {
    /// `torch._utils._rebuild_tensor_v2`
    RebuildTensorV2,
    /// `collections.OrderedDict`
    OrderedDict,
    /// `torch.<X>Storage`
    Storage(DType),
}

/// A storage referenced by a persistent id `('storage', cls, key, location, numel)`.
#[derive(Clone, Debug, PartialEq)]
pub struct StorageRef {
    pub dtype: DType,
    /// Archive entry name below `<prefix>/data/`.
    pub key: String,
    /// Number of elements the pickle claims (checked against the entry size by the loader).
    pub numel: u64,
}

/// A tensor view on a storage (`_rebuild_tensor_v2(storage, offset, size, stride, ...)`).
#[derive(Clone, Debug, PartialEq)]
pub struct TensorRef {
    pub storage: StorageRef,
    /// Offset in elements.
    pub offset: u64,
    pub size: Vec<u64>,
    pub stride: Vec<u64>,
}

/// One unpickled value.
#[derive(Clone, Debug, PartialEq)]
pub enum Node {
    None,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    Tuple(Vec<Id>),
    List(Vec<Id>),
    /// Key/value pairs in insertion order (a plain dict or an OrderedDict).
    Dict(Vec<(Id, Id)>),
    Global(Global),
    Storage(StorageRef),
    Tensor(TensorRef),
}

/// Result of unpickling: the value arena and the root value.
#[derive(Debug)]
pub struct Pickle {
    pub nodes: Vec<Node>,
    pub root: Id,
}

/// Largest number of tensor dimensions accepted.
const MAX_NDIM: usize = 16;

#[derive(Clone, Copy)]
enum Slot {
    Mark,
    Val(Id),
}

fn bad(msg: impl std::fmt::Display) -> Error {
    Error::corrupt(format!("checkpoint pickle: {msg}"))
}

struct Reader<'a> {
    b: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.b.len())
            .ok_or_else(|| bad(format!("truncated: {n} bytes wanted at offset {} of {}", self.pos, self.b.len())))?;
        let s = &self.b[self.pos..end];
        self.pos = end;
        Ok(s)
    }
    fn u8(&mut self) -> Result<u8> {
        Ok(self.take(1)?[0])
    }
    fn u16(&mut self) -> Result<u16> {
        Ok(u16::from_le_bytes(self.take(2)?.try_into().unwrap()))
    }
    fn u32(&mut self) -> Result<u32> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into().unwrap()))
    }
    fn u64(&mut self) -> Result<u64> {
        Ok(u64::from_le_bytes(self.take(8)?.try_into().unwrap()))
    }
    fn line(&mut self) -> Result<&'a str> {
        let rest = &self.b[self.pos..];
        let n = rest.iter().position(|&c| c == b'\n').ok_or_else(|| bad("unterminated GLOBAL line"))?;
        let s = std::str::from_utf8(&rest[..n]).map_err(|_| bad("GLOBAL name is not UTF-8"))?;
        self.pos += n + 1;
        Ok(s)
    }
    fn utf8(&mut self, n: usize) -> Result<String> {
        let s = self.take(n)?;
        std::str::from_utf8(s).map(str::to_owned).map_err(|_| bad("string is not valid UTF-8"))
    }
}

struct Machine {
    nodes: Vec<Node>,
    stack: Vec<Slot>,
    memo: HashMap<u32, Id>,
}

impl Machine {
    fn push(&mut self, n: Node) {
        self.nodes.push(n);
        self.stack.push(Slot::Val(self.nodes.len() - 1));
    }
    fn pop(&mut self) -> Result<Id> {
        match self.stack.pop() {
            Some(Slot::Val(id)) => Ok(id),
            Some(Slot::Mark) => Err(bad("unexpected MARK on the stack")),
            None => Err(bad("stack underflow")),
        }
    }
    fn top(&self) -> Result<Id> {
        match self.stack.last() {
            Some(Slot::Val(id)) => Ok(*id),
            Some(Slot::Mark) => Err(bad("unexpected MARK on the stack")),
            None => Err(bad("stack underflow")),
        }
    }
    /// Pops everything above the topmost MARK (and the MARK).
    ///
    /// Port of `pickle._Unpickler.pop_mark` (CPython `pickle.py`, as
    /// `torch._weights_only_unpickler.Unpickler.load` uses it).
    fn pop_mark(&mut self) -> Result<Vec<Id>> {
        let m = self.stack.iter().rposition(|s| matches!(s, Slot::Mark)).ok_or_else(|| bad("no MARK on the stack"))?;
        let items = self.stack[m + 1..]
            .iter()
            .map(|s| match s {
                Slot::Val(id) => *id,
                Slot::Mark => unreachable!("rposition found the topmost mark"),
            })
            .collect();
        self.stack.truncate(m);
        Ok(items)
    }
    fn pop_n(&mut self, n: usize) -> Result<Vec<Id>> {
        let mut v = Vec::with_capacity(n);
        for _ in 0..n {
            v.push(self.pop()?);
        }
        v.reverse();
        Ok(v)
    }
    fn int(&self, id: Id, what: &str) -> Result<i64> {
        match &self.nodes[id] {
            Node::Int(i) => Ok(*i),
            Node::Bool(b) => Ok(*b as i64),
            other => Err(bad(format!("{what}: expected an int, found {}", kind(other)))),
        }
    }
    fn uint(&self, id: Id, what: &str) -> Result<u64> {
        let v = self.int(id, what)?;
        u64::try_from(v).map_err(|_| bad(format!("{what}: negative value {v}")))
    }
    fn int_tuple(&self, id: Id, what: &str) -> Result<Vec<u64>> {
        match &self.nodes[id] {
            Node::Tuple(items) | Node::List(items) => {
                if items.len() > MAX_NDIM {
                    return Err(bad(format!("{what}: {} dimensions (at most {MAX_NDIM})", items.len())));
                }
                items.iter().map(|&i| self.uint(i, what)).collect()
            }
            other => Err(bad(format!("{what}: expected a tuple of ints, found {}", kind(other)))),
        }
    }
    /// Port of the `SETITEM` / `SETITEMS` opcodes of `torch._weights_only_unpickler.Unpickler.load` (torch 2.x,
    /// CPU).
    fn set_items(&mut self, dict: Id, items: &[Id]) -> Result<()> {
        if !items.len().is_multiple_of(2) {
            return Err(bad("SETITEMS with an odd number of items"));
        }
        match &mut self.nodes[dict] {
            Node::Dict(pairs) => {
                pairs.extend(items.chunks_exact(2).map(|c| (c[0], c[1])));
                Ok(())
            }
            other => Err(bad(format!("SETITEM(S) on a {}", kind(other)))),
        }
    }
    /// Port of the `APPEND` / `APPENDS` opcodes of `torch._weights_only_unpickler.Unpickler.load` (torch 2.x,
    /// CPU).
    fn append(&mut self, list: Id, items: &[Id]) -> Result<()> {
        match &mut self.nodes[list] {
            Node::List(v) => {
                v.extend_from_slice(items);
                Ok(())
            }
            other => Err(bad(format!("APPEND(S) on a {}", kind(other)))),
        }
    }
    /// Port of the `GLOBAL` allow-list check of `torch._weights_only_unpickler.Unpickler.load` (a subset of
    /// `torch._weights_only_unpickler._get_allowed_globals`) (torch 2.x, CPU).
    fn global(module: &str, name: &str) -> Result<Global> {
        match (module, name) {
            ("torch._utils", "_rebuild_tensor_v2") => Ok(Global::RebuildTensorV2),
            ("collections", "OrderedDict") => Ok(Global::OrderedDict),
            ("torch", cls) => DType::from_storage_class(cls)
                .map(Global::Storage)
                .ok_or_else(|| bad(format!("GLOBAL 'torch.{cls}' is not in the allow-list"))),
            _ => Err(bad(format!(
                "GLOBAL '{module}.{name}' is not in the allow-list (only tensors, storages, \
                 OrderedDict and plain Python values are accepted)"
            ))),
        }
    }
    /// Port of the `persistent_load` closure of `torch.serialization._load` (`('storage', cls, key, location,
    /// numel)` records) (torch 2.x, CPU).
    fn persistent_load(&mut self, pid: Id) -> Result<Node> {
        let items = match &self.nodes[pid] {
            Node::Tuple(items) => items.clone(),
            other => return Err(bad(format!("persistent id is a {}, expected a tuple", kind(other)))),
        };
        if items.len() != 5 {
            return Err(bad(format!("persistent id has {} fields, expected 5", items.len())));
        }
        match &self.nodes[items[0]] {
            Node::Str(s) if s == "storage" => {}
            _ => return Err(bad("persistent id is not a 'storage' reference")),
        }
        let dtype = match &self.nodes[items[1]] {
            Node::Global(Global::Storage(d)) => *d,
            _ => return Err(bad("persistent id: storage type is not an allow-listed storage class")),
        };
        let key = match &self.nodes[items[2]] {
            Node::Str(s) if !s.is_empty() && s.len() <= 256 => s.clone(),
            _ => return Err(bad("persistent id: storage key is not a short string")),
        };
        let numel = self.uint(items[4], "storage numel")?;
        Ok(Node::Storage(StorageRef { dtype, key, numel }))
    }
    /// Port of the `REDUCE` opcode of `torch._weights_only_unpickler.Unpickler.load` for
    /// `torch._utils._rebuild_tensor_v2` and `collections.OrderedDict` (torch 2.x, CPU).
    fn reduce(&mut self, func: Id, args: Id) -> Result<Node> {
        let args = match &self.nodes[args] {
            Node::Tuple(a) => a.clone(),
            other => return Err(bad(format!("REDUCE arguments are a {}, expected a tuple", kind(other)))),
        };
        match &self.nodes[func] {
            Node::Global(Global::OrderedDict) => {
                if args.is_empty() {
                    Ok(Node::Dict(Vec::new()))
                } else {
                    Err(bad("OrderedDict(...) with arguments is not supported"))
                }
            }
            Node::Global(Global::RebuildTensorV2) => {
                if args.len() < 4 {
                    return Err(bad("_rebuild_tensor_v2 with fewer than 4 arguments"));
                }
                let storage = match &self.nodes[args[0]] {
                    Node::Storage(s) => s.clone(),
                    other => return Err(bad(format!("_rebuild_tensor_v2: first argument is a {}", kind(other)))),
                };
                let offset = self.uint(args[1], "tensor storage offset")?;
                let size = self.int_tuple(args[2], "tensor size")?;
                let stride = self.int_tuple(args[3], "tensor stride")?;
                if size.len() != stride.len() {
                    return Err(bad("tensor size and stride have different lengths"));
                }
                Ok(Node::Tensor(TensorRef { storage, offset, size, stride }))
            }
            other => Err(bad(format!("REDUCE on a {} (only allow-listed globals may be called)", kind(other)))),
        }
    }
}

/// Short description of a node's type for error messages.
pub fn kind(n: &Node) -> &'static str {
    match n {
        Node::None => "None",
        Node::Bool(_) => "bool",
        Node::Int(_) => "int",
        Node::Float(_) => "float",
        Node::Str(_) => "str",
        Node::Tuple(_) => "tuple",
        Node::List(_) => "list",
        Node::Dict(_) => "dict",
        Node::Global(_) => "global",
        Node::Storage(_) => "storage",
        Node::Tensor(_) => "tensor",
    }
}

/// Unpickles `bytes` (protocols 2-5 subset) with the allow-list described in the module doc.
///
/// Port of `torch._weights_only_unpickler.Unpickler.load` (`torch.load(weights_only=True)`'s opcode loop)
/// (torch 2.x, CPU).
pub fn unpickle(bytes: &[u8]) -> Result<Pickle> {
    let mut r = Reader { b: bytes, pos: 0 };
    let mut m = Machine { nodes: Vec::new(), stack: Vec::new(), memo: HashMap::new() };
    loop {
        let at = r.pos;
        let op = r.u8()?;
        match op {
            0x80 => {
                let proto = r.u8()?;
                if proto > 5 {
                    return Err(bad(format!("unsupported pickle protocol {proto}")));
                }
            }
            0x95 => {
                r.u64()?; // FRAME: length hint only
            }
            b'.' => {
                let root = m.pop()?;
                return Ok(Pickle { nodes: m.nodes, root });
            }
            b'(' => m.stack.push(Slot::Mark),
            b'}' => m.push(Node::Dict(Vec::new())),
            b']' => m.push(Node::List(Vec::new())),
            b')' => m.push(Node::Tuple(Vec::new())),
            b'N' => m.push(Node::None),
            0x88 => m.push(Node::Bool(true)),
            0x89 => m.push(Node::Bool(false)),
            b'J' => {
                let v = r.u32()? as i32;
                m.push(Node::Int(v as i64))
            }
            b'K' => {
                let v = r.u8()?;
                m.push(Node::Int(v as i64))
            }
            b'M' => {
                let v = r.u16()?;
                m.push(Node::Int(v as i64))
            }
            0x8a => {
                // LONG1: little-endian two's complement, n bytes
                let n = r.u8()? as usize;
                let s = r.take(n)?;
                if n > 8 {
                    return Err(bad("LONG1 integer wider than 64 bits"));
                }
                let mut v: i64 = 0;
                for (i, &byte) in s.iter().enumerate() {
                    v |= (byte as i64) << (8 * i);
                }
                if n > 0 && n < 8 && s[n - 1] & 0x80 != 0 {
                    v -= 1i64 << (8 * n);
                }
                m.push(Node::Int(v))
            }
            b'G' => {
                let v = f64::from_be_bytes(r.take(8)?.try_into().unwrap());
                m.push(Node::Float(v))
            }
            b'X' => {
                let n = r.u32()? as usize;
                let s = r.utf8(n)?;
                m.push(Node::Str(s))
            }
            0x8c => {
                let n = r.u8()? as usize;
                let s = r.utf8(n)?;
                m.push(Node::Str(s))
            }
            0x8d => {
                let n = usize::try_from(r.u64()?).map_err(|_| bad("string too long"))?;
                let s = r.utf8(n)?;
                m.push(Node::Str(s))
            }
            b'q' => {
                let i = r.u8()? as u32;
                let top = m.top()?;
                m.memo.insert(i, top);
            }
            b'r' => {
                let i = r.u32()?;
                let top = m.top()?;
                m.memo.insert(i, top);
            }
            0x94 => {
                let i = m.memo.len() as u32;
                let top = m.top()?;
                m.memo.insert(i, top);
            }
            b'h' | b'j' => {
                let i = if op == b'h' { r.u8()? as u32 } else { r.u32()? };
                let id = *m.memo.get(&i).ok_or_else(|| bad(format!("memo key {i} not defined")))?;
                m.stack.push(Slot::Val(id));
            }
            b'c' => {
                let module = r.line()?;
                let name = r.line()?;
                let g = Machine::global(module, name)?;
                m.push(Node::Global(g))
            }
            0x93 => {
                let name = m.pop()?;
                let module = m.pop()?;
                let (module, name) = match (&m.nodes[module], &m.nodes[name]) {
                    (Node::Str(a), Node::Str(b)) => (a.clone(), b.clone()),
                    _ => return Err(bad("STACK_GLOBAL operands are not strings")),
                };
                let g = Machine::global(&module, &name)?;
                m.push(Node::Global(g))
            }
            b'Q' => {
                let pid = m.pop()?;
                let n = m.persistent_load(pid)?;
                m.push(n)
            }
            b't' => {
                let items = m.pop_mark()?;
                m.push(Node::Tuple(items))
            }
            0x85..=0x87 => {
                let items = m.pop_n((op - 0x84) as usize)?;
                m.push(Node::Tuple(items))
            }
            b'l' => {
                let items = m.pop_mark()?;
                m.push(Node::List(items))
            }
            b'd' => {
                let items = m.pop_mark()?;
                m.push(Node::Dict(Vec::new()));
                let d = m.top()?;
                m.set_items(d, &items)?;
            }
            b'R' => {
                let args = m.pop()?;
                let func = m.pop()?;
                let n = m.reduce(func, args)?;
                m.push(n)
            }
            b'b' => {
                // BUILD: only accepted on dicts (OrderedDict state such as `_metadata`),
                // and the state is ignored.
                let _state = m.pop()?;
                let obj = m.top()?;
                if !matches!(m.nodes[obj], Node::Dict(_)) {
                    return Err(bad(format!("BUILD on a {}", kind(&m.nodes[obj]))));
                }
            }
            b's' => {
                let v = m.pop()?;
                let k = m.pop()?;
                let d = m.top()?;
                m.set_items(d, &[k, v])?;
            }
            b'u' => {
                let items = m.pop_mark()?;
                let d = m.top()?;
                m.set_items(d, &items)?;
            }
            b'a' => {
                let v = m.pop()?;
                let l = m.top()?;
                m.append(l, &[v])?;
            }
            b'e' => {
                let items = m.pop_mark()?;
                let l = m.top()?;
                m.append(l, &items)?;
            }
            b'0' => {
                m.stack.pop().ok_or_else(|| bad("POP on an empty stack"))?;
            }
            _ => {
                return Err(bad(format!("unsupported pickle opcode 0x{op:02x} at offset {at}")));
            }
        }
    }
}

impl Pickle {
    /// The node with index `id`.
    pub fn node(&self, id: Id) -> &Node {
        &self.nodes[id]
    }
    /// The string value of `id`, if it is a string.
    pub fn str(&self, id: Id) -> Option<&str> {
        match &self.nodes[id] {
            Node::Str(s) => Some(s),
            _ => None,
        }
    }
    /// Key/value pairs of a dict node.
    pub fn dict(&self, id: Id) -> Option<&[(Id, Id)]> {
        match &self.nodes[id] {
            Node::Dict(p) => Some(p),
            _ => None,
        }
    }
    /// Looks up a string key in a dict node (the last occurrence wins, as in Python).
    pub fn get(&self, dict: Id, key: &str) -> Option<Id> {
        self.dict(dict)?.iter().rev().find(|(k, _)| self.str(*k) == Some(key)).map(|&(_, v)| v)
    }
}
