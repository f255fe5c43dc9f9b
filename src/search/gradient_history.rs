//! The last Q actor-gradient snapshots, the columns of G = [g_{t-Q+1} ... g_t] (Eq. 2 of the
//! paper), as a ring buffer.
//!
//! Storage: one `Vec<f32>` of at most `D * Q` values, one snapshot contiguous per column
//! (column-major D x Q). The buffer grows as snapshots arrive (no `D * Q` allocation up
//! front, so reading a hostile checkpoint cannot allocate more than the bytes it holds),
//! and once full the oldest column is overwritten in place: `push` is one O(D) copy and
//! never allocates after the buffer is full.
//!
//! Stride: with `stride = s`, only one of every `s` calls of [`GradientHistory::push`] is
//! kept: the 1st, the (s+1)-th, the (2s+1)-th, ... (calls numbered from 1 since creation or
//! the last [`GradientHistory::clear`]). The others cost nothing beyond a counter increment.
//!
//! Default Q = 64. The paper does not give Q. 64 is the `grad_window` default of the
//! config: it is about 4x the rank r = 15 (so the top-15 directions are estimated from
//! several times more samples than directions, not from r snapshots that trivially span
//! themselves), it covers the last 64 actor updates (with TD3's policy delay 2, the last
//! 128 env steps), so the subspace tracks the current phase of training; and it keeps the
//! memory at D * 64 * 4 bytes (18.5 MB for HalfCheetah, 41 MB for Humanoid) and the Gram
//! matrix at 64 x 64. The signal study (docs/search-signal-study.md) used the same 64.

use crate::error::{Error, Result};

/// Magic bytes of the serialized form.
const MAGIC: &[u8; 4] = b"TGH1";
/// Upper bound on Q accepted anywhere (the config's bound).
pub const MAX_WINDOW: usize = 65_536;
/// Upper bound on D accepted when reading (2^32 parameters; 16 GiB per snapshot).
pub const MAX_DIM: usize = 1 << 32;

/// Ring buffer of the last `window` gradient snapshots of dimension `dim`.
#[derive(Clone, Debug, PartialEq)]
pub struct GradientHistory {
    dim: usize,
    window: usize,
    stride: u32,
    /// `push` calls since creation / `clear` (drives the stride).
    pushes: u64,
    /// Column-major, `len * dim` values while filling, `window * dim` once full.
    data: Vec<f32>,
    /// Number of stored snapshots (<= window).
    len: usize,
    /// Column that the next kept snapshot overwrites (== oldest column once full).
    head: usize,
}

impl GradientHistory {
    /// An empty history for gradients of `dim` values, keeping `window` (Q) snapshots and
    /// one of every `stride` pushes.
    pub fn new(dim: usize, window: usize, stride: u32) -> Result<Self> {
        if dim == 0 || dim > MAX_DIM {
            return Err(Error::invalid(format!("gradient history: dim {dim} is out of range [1, {MAX_DIM}]")));
        }
        if window == 0 || window > MAX_WINDOW {
            return Err(Error::invalid(format!(
                "gradient history: grad_window {window} is out of range [1, {MAX_WINDOW}]"
            )));
        }
        if stride == 0 {
            return Err(Error::invalid("gradient history: grad_stride must be >= 1"));
        }
        if dim.checked_mul(window).and_then(|n| n.checked_mul(4)).is_none() {
            return Err(Error::invalid("gradient history: dim * grad_window overflows"));
        }
        Ok(GradientHistory { dim, window, stride, pushes: 0, data: Vec::new(), len: 0, head: 0 })
    }

    /// Gradient dimension D.
    pub fn dim(&self) -> usize {
        self.dim
    }
    /// Capacity Q.
    pub fn window(&self) -> usize {
        self.window
    }
    /// Stride (one push of every `stride` is kept).
    pub fn stride(&self) -> u32 {
        self.stride
    }
    /// Number of stored snapshots (<= Q).
    pub fn len(&self) -> usize {
        self.len
    }
    /// True when no snapshot is stored.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    /// True when Q snapshots are stored.
    pub fn is_full(&self) -> bool {
        self.len == self.window
    }
    /// Total `push` calls since creation or the last `clear` (kept or not).
    pub fn pushes(&self) -> u64 {
        self.pushes
    }

    /// Offer one gradient snapshot. Kept if it is the first of its stride group (see the
    /// module docs); returns whether it was kept. A wrong length is an error (and does not
    /// count as a push); a kept snapshot with a NaN or infinite entry is an error and is not
    /// stored (the push still counts, so the stride phase stays aligned with the updates).
    pub fn push(&mut self, g: &[f32]) -> Result<bool> {
        if g.len() != self.dim {
            return Err(Error::dim(format!("gradient history: snapshot has {} values, expected {}", g.len(), self.dim)));
        }
        let keep = self.pushes.is_multiple_of(self.stride as u64);
        // Saturating: a run makes far fewer than 2^62 updates, and a loaded count is bounded
        // (`read_from`, and by the actor updates in the checkpoint's semantic check).
        self.pushes = self.pushes.saturating_add(1);
        if !keep {
            return Ok(false);
        }
        if let Some(i) = g.iter().position(|v| !v.is_finite()) {
            return Err(Error::non_finite(format!("gradient history: snapshot entry {i} is {}", g[i])));
        }
        let d = self.dim;
        if self.len < self.window {
            // Filling: columns are appended in order, head == len.
            self.data.extend_from_slice(g);
            self.len += 1;
            self.head = self.len % self.window;
        } else {
            self.data[self.head * d..(self.head + 1) * d].copy_from_slice(g);
            self.head = (self.head + 1) % self.window;
        }
        Ok(true)
    }

    /// Forget all snapshots and restart the stride count (the capacity is kept).
    pub fn clear(&mut self) {
        self.data.clear();
        self.len = 0;
        self.head = 0;
        self.pushes = 0;
    }

    /// Index in storage of the i-th snapshot in chronological order (0 = oldest).
    fn slot(&self, i: usize) -> usize {
        if self.len < self.window {
            i
        } else {
            (self.head + i) % self.window
        }
    }

    /// The i-th stored snapshot in chronological order (0 = oldest), if it exists.
    pub fn get(&self, i: usize) -> Option<&[f32]> {
        if i >= self.len {
            return None;
        }
        let s = self.slot(i);
        Some(&self.data[s * self.dim..(s + 1) * self.dim])
    }

    /// The most recent snapshot.
    pub fn latest(&self) -> Option<&[f32]> {
        if self.len == 0 {
            None
        } else {
            self.get(self.len - 1)
        }
    }

    /// The stored snapshots in chronological order (oldest first): the columns of G.
    pub fn columns(&self) -> Vec<&[f32]> {
        (0..self.len).map(|i| self.get(i).expect("i < len")).collect()
    }

    /// The matrix view of G in chronological column order without copying: the storage is
    /// at most two contiguous column-major blocks, `(older, newer)`; G = [older | newer].
    /// `older` has `older.len() / dim` columns. Before the buffer wraps `newer` is empty.
    pub fn matrix_parts(&self) -> (&[f32], &[f32]) {
        let d = self.dim;
        if self.len < self.window || self.head == 0 {
            (&self.data[..], &[])
        } else {
            (&self.data[self.head * d..], &self.data[..self.head * d])
        }
    }

    /// A copy of G (D x len, column-major, chronological order).
    pub fn to_matrix(&self) -> Vec<f32> {
        let (a, b) = self.matrix_parts();
        let mut m = Vec::with_capacity(a.len() + b.len());
        m.extend_from_slice(a);
        m.extend_from_slice(b);
        m
    }

    /// Append the serialized history to `w` (little-endian): magic "TGH1", dim (u64),
    /// window (u64), stride (u32), pushes (u64), len (u64), then the `len` snapshots in
    /// chronological order as f32.
    pub fn write_to(&self, w: &mut Vec<u8>) {
        w.reserve(4 + 8 * 4 + 4 + self.len * self.dim * 4);
        w.extend_from_slice(MAGIC);
        w.extend_from_slice(&(self.dim as u64).to_le_bytes());
        w.extend_from_slice(&(self.window as u64).to_le_bytes());
        w.extend_from_slice(&self.stride.to_le_bytes());
        w.extend_from_slice(&self.pushes.to_le_bytes());
        w.extend_from_slice(&(self.len as u64).to_le_bytes());
        let (a, b) = self.matrix_parts();
        for v in a.iter().chain(b.iter()) {
            w.extend_from_slice(&v.to_le_bytes());
        }
    }

    /// Read a history written by [`GradientHistory::write_to`], advancing `r` past it.
    /// Every size is validated before anything is allocated; truncated, inconsistent or
    /// non-finite data is an `ErrorKind::CorruptFile` error.
    pub fn read_from(r: &mut &[u8]) -> Result<Self> {
        let mut cur: &[u8] = r;
        let take = |cur: &mut &[u8], n: usize, what: &str| -> Result<Vec<u8>> {
            if cur.len() < n {
                return Err(Error::corrupt(format!("gradient history: truncated at {what}")));
            }
            let (h, t) = cur.split_at(n);
            *cur = t;
            Ok(h.to_vec())
        };
        let u64_at = |cur: &mut &[u8], what: &str| -> Result<u64> {
            Ok(u64::from_le_bytes(take(cur, 8, what)?.try_into().unwrap()))
        };
        if take(&mut cur, 4, "magic")?.as_slice() != MAGIC {
            return Err(Error::corrupt("gradient history: bad magic (not a TGH1 block)"));
        }
        let dim = u64_at(&mut cur, "dim")?;
        let window = u64_at(&mut cur, "window")?;
        let stride = u32::from_le_bytes(take(&mut cur, 4, "stride")?.try_into().unwrap());
        let pushes = u64_at(&mut cur, "pushes")?;
        let len = u64_at(&mut cur, "len")?;
        if dim == 0 || dim > MAX_DIM as u64 {
            return Err(Error::corrupt(format!("gradient history: dim {dim} out of range")));
        }
        if window == 0 || window > MAX_WINDOW as u64 {
            return Err(Error::corrupt(format!("gradient history: window {window} out of range")));
        }
        if stride == 0 {
            return Err(Error::corrupt("gradient history: stride 0"));
        }
        if len > window {
            return Err(Error::corrupt(format!("gradient history: len {len} > window {window}")));
        }
        // Each kept snapshot needs at least one push.
        let min_pushes = if len == 0 { 0 } else { (len - 1).saturating_mul(stride as u64) + 1 };
        if pushes < min_pushes {
            return Err(Error::corrupt(format!("gradient history: {pushes} pushes cannot hold {len} snapshots")));
        }
        // The checkpoint's step counters are below 2^62 (checkpoint::check_semantics), and
        // every push is an actor update.
        if pushes >= 1 << 62 {
            return Err(Error::corrupt(format!("gradient history: {pushes} pushes out of range")));
        }
        let (dim, window, len) = (dim as usize, window as usize, len as usize);
        let nbytes = dim
            .checked_mul(len)
            .and_then(|n| n.checked_mul(4))
            .ok_or_else(|| Error::corrupt("gradient history: size overflows"))?;
        if cur.len() < nbytes {
            return Err(Error::corrupt(format!(
                "gradient history: needs {nbytes} bytes of snapshots, {} left",
                cur.len()
            )));
        }
        let mut h = GradientHistory::new(dim, window, stride).map_err(|e| Error::corrupt(e.message))?;
        let (body, rest) = cur.split_at(nbytes);
        h.data = Vec::with_capacity(dim * len);
        for (i, c) in body.chunks_exact(4).enumerate() {
            let v = f32::from_le_bytes(c.try_into().unwrap());
            if !v.is_finite() {
                return Err(Error::corrupt(format!("gradient history: value {i} is not finite")));
            }
            h.data.push(v);
        }
        h.len = len;
        h.head = len % window;
        h.pushes = pushes;
        *r = rest;
        Ok(h)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn snap(d: usize, k: usize) -> Vec<f32> {
        (0..d).map(|j| (k * 100 + j) as f32).collect()
    }
    fn ids(h: &GradientHistory) -> Vec<usize> {
        h.columns().iter().map(|c| c[0] as usize / 100).collect()
    }

    #[test]
    fn ring_keeps_last_q_in_order() {
        let mut h = GradientHistory::new(3, 4, 1).unwrap();
        assert!(h.is_empty());
        assert!(h.latest().is_none());
        for k in 0..10 {
            assert!(h.push(&snap(3, k)).unwrap());
            let expect: Vec<usize> = (k.saturating_sub(3)..=k).collect();
            assert_eq!(ids(&h), expect, "after push {k}");
            assert_eq!(h.latest().unwrap()[0] as usize / 100, k);
            // matrix view agrees with the column list
            let m = h.to_matrix();
            let cols: Vec<f32> = h.columns().concat();
            assert_eq!(m, cols);
            let (a, b) = h.matrix_parts();
            assert_eq!(a.len() + b.len(), h.len() * 3);
        }
        assert!(h.is_full());
        assert_eq!(h.len(), 4);
        assert_eq!(h.get(0).unwrap(), &snap(3, 6)[..]);
        assert!(h.get(4).is_none());
        h.clear();
        assert!(h.is_empty());
        assert_eq!(h.pushes(), 0);
        h.push(&snap(3, 42)).unwrap();
        assert_eq!(ids(&h), vec![42]);
    }

    #[test]
    fn stride_keeps_one_of_every_s() {
        let mut h = GradientHistory::new(2, 3, 3).unwrap();
        let mut kept = vec![];
        for k in 0..12 {
            if h.push(&snap(2, k)).unwrap() {
                kept.push(k);
            }
        }
        assert_eq!(kept, vec![0, 3, 6, 9]);
        assert_eq!(ids(&h), vec![3, 6, 9]);
        assert_eq!(h.pushes(), 12);
    }

    #[test]
    fn bad_input_is_rejected_without_damage() {
        assert!(GradientHistory::new(0, 4, 1).is_err());
        assert!(GradientHistory::new(4, 0, 1).is_err());
        assert!(GradientHistory::new(4, 4, 0).is_err());
        assert!(GradientHistory::new(4, MAX_WINDOW + 1, 1).is_err());
        let mut h = GradientHistory::new(3, 2, 1).unwrap();
        h.push(&snap(3, 1)).unwrap();
        assert!(h.push(&[1.0, 2.0]).is_err());
        assert!(h.push(&[1.0, f32::NAN, 2.0]).is_err());
        assert!(h.push(&[1.0, f32::INFINITY, 2.0]).is_err());
        assert_eq!(ids(&h), vec![1]);
    }

    #[test]
    fn serialization_round_trips_in_every_phase() {
        for n_push in [0usize, 1, 3, 5, 7, 11] {
            let mut h = GradientHistory::new(5, 4, 2).unwrap();
            for k in 0..n_push {
                h.push(&snap(5, k)).unwrap();
            }
            let mut bytes = vec![9u8]; // something before
            h.write_to(&mut bytes);
            bytes.extend_from_slice(b"xyz");
            let mut r: &[u8] = &bytes[1..];
            let mut g = GradientHistory::read_from(&mut r).unwrap();
            assert_eq!(r, b"xyz");
            assert_eq!(g.columns(), h.columns());
            assert_eq!((g.len(), g.pushes(), g.dim(), g.window(), g.stride()), (h.len(), h.pushes(), 5, 4, 2));
            // Continues identically after load.
            for k in 100..106 {
                assert_eq!(g.push(&snap(5, k)).unwrap(), h.push(&snap(5, k)).unwrap());
                assert_eq!(g.columns(), h.columns());
            }
        }
    }

    #[test]
    fn corrupt_bytes_are_errors_not_panics() {
        let mut h = GradientHistory::new(4, 3, 1).unwrap();
        for k in 0..5 {
            h.push(&snap(4, k)).unwrap();
        }
        let mut bytes = Vec::new();
        h.write_to(&mut bytes);
        // Every truncation fails cleanly.
        for cut in 0..bytes.len() {
            let mut r: &[u8] = &bytes[..cut];
            let e = GradientHistory::read_from(&mut r).unwrap_err();
            assert_eq!(e.kind, crate::error::ErrorKind::CorruptFile);
        }
        let patch = |off: usize, val: &[u8]| {
            let mut b = bytes.clone();
            b[off..off + val.len()].copy_from_slice(val);
            GradientHistory::read_from(&mut &b[..])
        };
        assert!(patch(0, b"XXXX").is_err());
        assert!(patch(4, &0u64.to_le_bytes()).is_err()); // dim 0
        assert!(patch(4, &u64::MAX.to_le_bytes()).is_err()); // huge dim
        assert!(patch(12, &0u64.to_le_bytes()).is_err()); // window 0
        assert!(patch(12, &2u64.to_le_bytes()).is_err()); // len 3 > window 2
        assert!(patch(20, &0u32.to_le_bytes()).is_err()); // stride 0
        assert!(patch(24, &u64::MAX.to_le_bytes()).unwrap_err().message.contains("out of range")); // pushes 2^64 - 1
        assert!(patch(24, &1u64.to_le_bytes()).is_err()); // too few pushes
        assert!(patch(32, &(1u64 << 40).to_le_bytes()).is_err()); // hostile len
        assert!(patch(40, &f32::NAN.to_le_bytes()).is_err()); // non-finite value
        assert!(patch(0, b"TGH1").is_ok());
    }
}
