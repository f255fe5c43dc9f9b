//! Attention and layer-norm kernels of the forward pass. Each public function dispatches
//! once to a copy compiled for AVX-512 or AVX2+FMA when the CPU supports it (same math,
//! wider vectors; products are accumulated with fused multiply-adds, `mul_add`, on every
//! path).

use super::Dims;
use crate::simd::{dispatch, softmax_unnormalized, sum8};

dispatch!(layer_norm, layer_norm_imp, (x: &mut [f32], e: usize));
dispatch!(feature_attention, feature_attention_imp,
    (qkv: &[f32], att: &mut [f32], dm: &Dims, rows: usize, q0: usize, nq: usize, scores: &mut [f32]));
dispatch!(item_attention_train, item_attention_train_imp,
    (qkv: &[f32], att: &mut [f32], dm: &Dims, n: usize, scores: &mut [f32]));
dispatch!(item_attention_column, item_attention_column_imp,
    (q: &[f32], att: &mut [f32], rows: usize, rs: usize, off0: usize, h: usize, d: usize, kvcol: &[f32], n: usize, scores: &mut [f32]));

/// Test-row item attention for one token column: for each of `rows` rows (stride `rs`,
/// the column's E values at `off0`) and head, `softmax(q_h K0^T / sqrt(d)) V0` over the
/// `n` train rows' head-0 keys (stored transposed, d x n) and values (n x d) in `kvcol`.
/// Scores for all keys are accumulated at once (vectors over the keys), so no
/// horizontal sums are needed.
///
/// Reproduces `torch.nn.functional.scaled_dot_product_attention` as
/// `MultiHeadAttention.compute_attention_heads` calls it for the test rows, keys/values of head 0 broadcast
/// to all heads (tabpfn 2.2.1, torch 2.x CPU; f32, not bit-identical to torch's kernel).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn item_attention_column_imp(
    q: &[f32],
    att: &mut [f32],
    rows: usize,
    rs: usize,
    off0: usize,
    h: usize,
    d: usize,
    kvcol: &[f32],
    n: usize,
    scores: &mut [f32],
) {
    let scale = 1.0 / (d as f32).sqrt();
    let (kt, v) = kvcol[..2 * n * d].split_at(n * d);
    let blocked = match (d, n.div_ceil(16) * 16) {
        (32, 16) => item_col_blocked::<32, 16>(q, att, rows, rs, off0, h, kt, v, n, scale),
        (32, 32) => item_col_blocked::<32, 32>(q, att, rows, rs, off0, h, kt, v, n, scale),
        (32, 48) => item_col_blocked::<32, 48>(q, att, rows, rs, off0, h, kt, v, n, scale),
        (32, 64) => item_col_blocked::<32, 64>(q, att, rows, rs, off0, h, kt, v, n, scale),
        (16, 16) => item_col_blocked::<16, 16>(q, att, rows, rs, off0, h, kt, v, n, scale),
        (16, 32) => item_col_blocked::<16, 32>(q, att, rows, rs, off0, h, kt, v, n, scale),
        (16, 48) => item_col_blocked::<16, 48>(q, att, rows, rs, off0, h, kt, v, n, scale),
        (16, 64) => item_col_blocked::<16, 64>(q, att, rows, rs, off0, h, kt, v, n, scale),
        _ => false,
    };
    if blocked {
        return;
    }
    let s = &mut scores[..n];
    for r in 0..rows {
        for hh in 0..h {
            let off = r * rs + off0 + hh * d;
            let qh = &q[off..off + d];
            s.fill(0.0);
            for (dd, &qd) in qh.iter().enumerate() {
                for (su, &k) in s.iter_mut().zip(&kt[dd * n..(dd + 1) * n]) {
                    *su = qd.mul_add(k, *su);
                }
            }
            for su in s.iter_mut() {
                *su *= scale;
            }
            let inv = softmax_unnormalized(s);
            let o = &mut att[off..off + d];
            o.fill(0.0);
            for (u, &p) in s.iter().enumerate() {
                for (oj, &vj) in o.iter_mut().zip(&v[u * d..(u + 1) * d]) {
                    *oj = p.mul_add(vj, *oj);
                }
            }
            for oj in o.iter_mut() {
                *oj *= inv;
            }
        }
    }
}

/// [`item_attention_column_imp`] for head size `D` and `n <= NP` keys (NP a multiple of
/// 16): the keys in a zero-padded `D x NP` tile, 4 queries (rows x heads) at a time so
/// that the score and output accumulators form independent FMA chains. Returns true.
///
/// Reproduces `torch.nn.functional.scaled_dot_product_attention` (see [`item_attention_column_imp`]).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn item_col_blocked<const D: usize, const NP: usize>(
    q: &[f32],
    att: &mut [f32],
    rows: usize,
    rs: usize,
    off0: usize,
    h: usize,
    kt: &[f32],
    v: &[f32],
    n: usize,
    scale: f32,
) -> bool {
    let mut ktile = [[0f32; NP]; D];
    for (dd, row) in ktile.iter_mut().enumerate() {
        row[..n].copy_from_slice(&kt[dd * n..(dd + 1) * n]);
    }
    let total = rows * h;
    let at = |qi: usize| (qi / h) * rs + off0 + (qi % h) * D;
    let mut qi = 0;
    while qi < total {
        let nb = (total - qi).min(4);
        let mut qs = [[0f32; D]; 4];
        for (j, qj) in qs.iter_mut().enumerate() {
            let off = at(qi + j.min(nb - 1));
            for (x, &y) in qj.iter_mut().zip(&q[off..off + D]) {
                *x = y * scale;
            }
        }
        let mut acc = [[0f32; NP]; 4];
        for (dd, k) in ktile.iter().enumerate() {
            for j in 0..4 {
                let qv = qs[j][dd];
                for i in 0..NP {
                    acc[j][i] = qv.mul_add(k[i], acc[j][i]);
                }
            }
        }
        let mut inv = [0f32; 4];
        for j in 0..4 {
            inv[j] = softmax_unnormalized(&mut acc[j][..n]);
        }
        let mut o = [[0f32; D]; 4];
        for u in 0..n {
            let vv: &[f32; D] = v[u * D..(u + 1) * D].try_into().unwrap();
            for j in 0..4 {
                let p = acc[j][u];
                for x in 0..D {
                    o[j][x] = p.mul_add(vv[x], o[j][x]);
                }
            }
        }
        for j in 0..nb {
            let off = at(qi + j);
            for (dst, &val) in att[off..off + D].iter_mut().zip(&o[j]) {
                *dst = val * inv[j];
            }
        }
        qi += nb;
    }
    true
}

/// Reproduces `torch.nn.functional.layer_norm` (eps 1e-5, no affine) as
/// `tabpfn.architectures.base.layer.LayerNorm.forward` runs it (tabpfn 2.2.1, torch 2.x CPU).
#[inline(always)]
fn layer_norm_imp(x: &mut [f32], e: usize) {
    let inv = 1.0 / e as f32;
    for row in x.chunks_exact_mut(e) {
        let mean = sum8(row) * inv;
        let mut acc = [0f32; 8];
        let mut it = row.chunks_exact(8);
        for c in &mut it {
            for i in 0..8 {
                let dv = c[i] - mean;
                acc[i] += dv * dv;
            }
        }
        let mut var: f32 = it.remainder().iter().map(|v| (v - mean) * (v - mean)).sum();
        for a in acc {
            var += a;
        }
        let rstd = 1.0 / (var * inv + 1e-5).sqrt();
        for v in row.iter_mut() {
            *v = (*v - mean) * rstd;
        }
    }
}

/// Softmax attention of one query `q` over `n` keys `kv[u*stride + k_off..][..d]` and
/// values `kv[u*stride + v_off..][..d]`; writes `d` outputs. Head sizes that are a
/// multiple of 8 up to 64 use a copy with the size fixed at compile time, so the query,
/// the dot products and the output accumulator stay in vector registers.
///
/// Reproduces `torch.nn.functional.scaled_dot_product_attention` for one query (torch 2.x, CPU).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn attend(
    q: &[f32],
    kv: &[f32],
    n: usize,
    stride: usize,
    k_off: usize,
    v_off: usize,
    d: usize,
    scale: f32,
    scores: &mut [f32],
    out: &mut [f32],
) {
    match d {
        8 => attend_c::<8>(q, kv, n, stride, k_off, v_off, scale, scores, out),
        16 => attend_c::<16>(q, kv, n, stride, k_off, v_off, scale, scores, out),
        24 => attend_c::<24>(q, kv, n, stride, k_off, v_off, scale, scores, out),
        32 => attend_c::<32>(q, kv, n, stride, k_off, v_off, scale, scores, out),
        48 => attend_c::<48>(q, kv, n, stride, k_off, v_off, scale, scores, out),
        64 => attend_c::<64>(q, kv, n, stride, k_off, v_off, scale, scores, out),
        _ => attend_generic(q, kv, n, stride, k_off, v_off, d, scale, scores, out),
    }
}

/// Reproduces `torch.nn.functional.scaled_dot_product_attention` for one query, head size `D` (torch 2.x,
/// CPU).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn attend_c<const D: usize>(
    q: &[f32],
    kv: &[f32],
    n: usize,
    stride: usize,
    k_off: usize,
    v_off: usize,
    scale: f32,
    scores: &mut [f32],
    out: &mut [f32],
) {
    let mut qa = [0f32; D];
    for (a, &b) in qa.iter_mut().zip(&q[..D]) {
        *a = b * scale;
    }
    let s = &mut scores[..n];
    for (u, su) in s.iter_mut().enumerate() {
        let k: &[f32; D] = kv[u * stride + k_off..u * stride + k_off + D].try_into().unwrap();
        let mut acc = [0f32; 8];
        for c in 0..D / 8 {
            for i in 0..8 {
                acc[i] = qa[c * 8 + i].mul_add(k[c * 8 + i], acc[i]);
            }
        }
        *su = ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]));
    }
    let inv = softmax_unnormalized(s);
    let mut o = [0f32; D];
    for (u, &p) in s.iter().enumerate() {
        let v: &[f32; D] = kv[u * stride + v_off..u * stride + v_off + D].try_into().unwrap();
        for i in 0..D {
            o[i] = p.mul_add(v[i], o[i]);
        }
    }
    for (dst, &v) in out[..D].iter_mut().zip(&o) {
        *dst = v * inv;
    }
}

/// Reproduces `torch.nn.functional.scaled_dot_product_attention` for one query, any head size (torch 2.x,
/// CPU).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn attend_generic(
    q: &[f32],
    kv: &[f32],
    n: usize,
    stride: usize,
    k_off: usize,
    v_off: usize,
    d: usize,
    scale: f32,
    scores: &mut [f32],
    out: &mut [f32],
) {
    let s = &mut scores[..n];
    for (u, su) in s.iter_mut().enumerate() {
        let k = &kv[u * stride + k_off..u * stride + k_off + d];
        *su = q[..d].iter().zip(k).map(|(a, b)| a * b).sum::<f32>() * scale;
    }
    let inv = softmax_unnormalized(s);
    let out = &mut out[..d];
    out.fill(0.0);
    for (u, &p) in s.iter().enumerate() {
        let v = &kv[u * stride + v_off..u * stride + v_off + d];
        for (o, &vv) in out.iter_mut().zip(v) {
            *o = p.mul_add(vv, *o);
        }
    }
    for o in out.iter_mut() {
        *o *= inv;
    }
}

/// Feature attention within each row: queries are tokens `q0..q0+nq` of each row
/// (outputs written compactly, row-major rows x nq x E), keys/values all T tokens.
///
/// Reproduces `torch.nn.functional.scaled_dot_product_attention` as
/// `MultiHeadAttention.compute_attention_heads` calls it for `self_attn_between_features` (tabpfn 2.2.1,
/// torch 2.x CPU).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn feature_attention_imp(qkv: &[f32], att: &mut [f32], dm: &Dims, rows: usize, q0: usize, nq: usize, scores: &mut [f32]) {
    let Dims { e, h, d, t, .. } = *dm;
    let scale = 1.0 / (d as f32).sqrt();
    for r in 0..rows {
        let base = &qkv[r * t * 3 * e..(r + 1) * t * 3 * e];
        let att_row = &mut att[r * nq * e..(r + 1) * nq * e];
        let blocked = match (d, t.div_ceil(8) * 8) {
            (16, 8) => fa_row::<16, 8>(base, att_row, e, h, t, q0, nq, scale),
            (16, 16) => fa_row::<16, 16>(base, att_row, e, h, t, q0, nq, scale),
            (16, 24) => fa_row::<16, 24>(base, att_row, e, h, t, q0, nq, scale),
            (16, 32) => fa_row::<16, 32>(base, att_row, e, h, t, q0, nq, scale),
            (32, 8) => fa_row::<32, 8>(base, att_row, e, h, t, q0, nq, scale),
            (32, 16) => fa_row::<32, 16>(base, att_row, e, h, t, q0, nq, scale),
            (32, 24) => fa_row::<32, 24>(base, att_row, e, h, t, q0, nq, scale),
            (32, 32) => fa_row::<32, 32>(base, att_row, e, h, t, q0, nq, scale),
            _ => false,
        };
        if blocked {
            continue;
        }
        for qi in 0..nq {
            let tq = q0 + qi;
            for hh in 0..h {
                let q = &base[tq * 3 * e + hh * d..tq * 3 * e + hh * d + d];
                let out = &mut att[(r * nq + qi) * e + hh * d..(r * nq + qi) * e + hh * d + d];
                attend(q, base, t, 3 * e, e + hh * d, 2 * e + hh * d, d, scale, scores, out);
            }
        }
    }
}

/// Feature attention of one row with head size `D` and `T <= NP` tokens (NP a multiple
/// of 8): keys transposed into a zero-padded `D x NP` tile, scores of 4 queries at a
/// time accumulated in registers (independent FMA chains), then softmax and `P V`.
/// Returns true (handled).
///
/// Reproduces `torch.nn.functional.scaled_dot_product_attention` for one row's feature attention (see
/// [`feature_attention_imp`]).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn fa_row<const D: usize, const NP: usize>(
    base: &[f32],
    att_row: &mut [f32],
    e: usize,
    h: usize,
    t: usize,
    q0: usize,
    nq: usize,
    scale: f32,
) -> bool {
    for hh in 0..h {
        let mut kt = [[0f32; NP]; D];
        for u in 0..t {
            let k: &[f32; D] = base[u * 3 * e + e + hh * D..u * 3 * e + e + hh * D + D].try_into().unwrap();
            for dd in 0..D {
                kt[dd][u] = k[dd];
            }
        }
        let mut qi = 0;
        while qi < nq {
            let nblk = (nq - qi).min(4);
            let mut qs = [[0f32; D]; 4];
            for j in 0..4 {
                let tq = q0 + qi + j.min(nblk - 1);
                let q: &[f32; D] = base[tq * 3 * e + hh * D..tq * 3 * e + hh * D + D].try_into().unwrap();
                for dd in 0..D {
                    qs[j][dd] = q[dd] * scale;
                }
            }
            let mut acc = [[0f32; NP]; 4];
            for dd in 0..D {
                let k = &kt[dd];
                for j in 0..4 {
                    let qv = qs[j][dd];
                    for i in 0..NP {
                        acc[j][i] = qv.mul_add(k[i], acc[j][i]);
                    }
                }
            }
            let mut inv = [0f32; 4];
            for (j, a) in acc.iter_mut().enumerate() {
                inv[j] = softmax_unnormalized(&mut a[..t]);
            }
            // P V for the 4 queries together: independent FMA chains.
            let mut o = [[0f32; D]; 4];
            for u in 0..t {
                let v: &[f32; D] = base[u * 3 * e + 2 * e + hh * D..u * 3 * e + 2 * e + hh * D + D].try_into().unwrap();
                for j in 0..4 {
                    let p = acc[j][u];
                    for dd in 0..D {
                        o[j][dd] = p.mul_add(v[dd], o[j][dd]);
                    }
                }
            }
            for j in 0..nblk {
                let out = &mut att_row[(qi + j) * e + hh * D..(qi + j) * e + hh * D + D];
                for dd in 0..D {
                    out[dd] = o[j][dd] * inv[j];
                }
            }
            qi += nblk;
        }
    }
    true
}

/// Item attention among the `n` train rows, per token column and head.
///
/// Reproduces `torch.nn.functional.scaled_dot_product_attention` as
/// `MultiHeadAttention.compute_attention_heads` calls it for `self_attn_between_items` on the train rows
/// (tabpfn 2.2.1, torch 2.x CPU).
#[inline(always)]
fn item_attention_train_imp(qkv: &[f32], att: &mut [f32], dm: &Dims, n: usize, scores: &mut [f32]) {
    let Dims { e, h, d, t, .. } = *dm;
    let scale = 1.0 / (d as f32).sqrt();
    let stride = t * 3 * e;
    for col in 0..t {
        let kvcol = &qkv[col * 3 * e..];
        for r in 0..n {
            for hh in 0..h {
                let q = &qkv[(r * t + col) * 3 * e + hh * d..(r * t + col) * 3 * e + hh * d + d];
                let out = &mut att[(r * t + col) * e + hh * d..(r * t + col) * e + hh * d + d];
                attend(q, kvcol, n, stride, e + hh * d, 2 * e + hh * d, d, scale, scores, out);
            }
        }
    }
}
