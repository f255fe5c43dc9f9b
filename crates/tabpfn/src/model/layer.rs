//! One `PerFeatureEncoderLayer` (post-norm): feature attention, item attention, MLP, for
//! the train rows (all tokens, keeping head 0's item-attention K/V) and for chunks of test
//! rows (attending to the train rows' K/V).

use super::{kernels, Dims, Layer, TabPfnModel};
use crate::gemm::{gemm, Epilogue, PackedB};

/// Tokens per attention sub-chunk (its q/k/v and outputs stay in the L2 cache).
const SUB_TOKENS: usize = 384;

/// Rows per attention sub-chunk for rows of `t` tokens: about [`SUB_TOKENS`] tokens, and a
/// whole number of the GEMM's row strips when that is possible.
pub(super) fn sub_rows(t: usize) -> usize {
    let mr = crate::gemm::MR;
    let (mut a, mut b) = (t, mr);
    while b != 0 {
        (a, b) = (b, a % b);
    }
    let base = mr / a; // rows per whole number of strips
    let r = (SUB_TOKENS / t).max(1);
    if r >= base {
        r / base * base
    } else {
        r
    }
}

/// Scratch buffers reused by every layer.
pub(super) struct Workspace {
    qkv: Vec<f32>,
    att: Vec<f32>,
    hid: Vec<f32>,
    scores: Vec<f32>,
}

/// Floats per token column of the stored head-0 item-attention K/V of `n` train rows:
/// the keys as the attention kernel's tile (D x `key_pad(n)`, zero-padded), then the
/// values (n x D).
pub(super) fn kv_block(n: usize, d: usize) -> usize {
    d * (kernels::key_pad(n) + n)
}

/// Stores head 0's keys/values of `n` train tokens (token `u` at `src[u*stride..]`, key at
/// `k_off`, value at `v_off`) in the [`kv_block`] layout.
///
/// Keeps what `MultiHeadAttention.compute_qkv(reuse_first_head_kv=True)` reads of the train rows: head 0's
/// keys and values (`tabpfn.architectures.base.attention.full_attention`, tabpfn 2.2.1).
fn store_kv0(dst: &mut [f32], src: &[f32], n: usize, stride: usize, k_off: usize, v_off: usize, d: usize) {
    let (kt, v) = dst[..kv_block(n, d)].split_at_mut(d * kernels::key_pad(n));
    kernels::transpose_keys(kt, src, k_off, stride, n, d);
    for u in 0..n {
        v[u * d..(u + 1) * d].copy_from_slice(&src[u * stride + v_off..u * stride + v_off + d]);
    }
}

impl Workspace {
    /// Buffers for products over `tokens` tokens at a time, attention over `keys` keys and
    /// MLP sub-chunks of `budget` tokens.
    pub(super) fn new(d: &Dims, tokens: usize, keys: usize, budget: usize) -> Workspace {
        Workspace {
            qkv: vec![0f32; tokens * 3 * d.e],
            att: vec![0f32; tokens * d.e],
            hid: vec![0f32; budget.max(d.t).min(tokens.max(1)) * d.hid],
            scores: vec![0f32; kernels::scratch_len(keys.max(d.t), d.d)],
        }
    }
}

impl TabPfnModel {
    /// One layer for the train rows. Stores head 0's item-attention K/V of every token
    /// column into `kv` (T x n x [k(D), v(D)]). In the last layer only that is computed.
    ///
    /// Port of `tabpfn.architectures.base.layer.PerFeatureEncoderLayer.forward` for the train rows (tabpfn
    /// 2.2.1; the `new_x_train` branch of `attn_between_items` with
    /// `multiquery_item_attention_for_test_set=True`).
    #[allow(clippy::too_many_arguments)]
    pub(super) fn train_layer(
        &self,
        w: &Layer,
        dm: &Dims,
        n: usize,
        h: &mut [f32],
        kv: &mut [f32],
        ws: &mut Workspace,
        last: bool,
    ) {
        let Dims { e, d, t, .. } = *dm;
        let tok = n * t;
        if last {
            // Test rows only read the target column's K/V of the last layer.
            feature_attention(w, dm, n, h, ws, true);
            let kvt = &mut ws.qkv[..n * 2 * e];
            lin(kvt, &h[..n * e], n, &w.ia_kv, Epilogue::Store);
            let kb = kv_block(n, d);
            store_kv0(&mut kv[(t - 1) * kb..t * kb], kvt, n, 2 * e, 0, e, d);
            return;
        }
        feature_attention(w, dm, n, h, ws, false);
        // Item attention: Q, K, V for all train tokens.
        let qkv = &mut ws.qkv[..tok * 3 * e];
        gemm(qkv, 3 * e, h, e, tok, &w.ia_q, Epilogue::Store);
        gemm(&mut qkv[e..], 3 * e, h, e, tok, &w.ia_kv, Epilogue::Store);
        let kb = kv_block(n, d);
        for col in 0..t {
            store_kv0(&mut kv[col * kb..(col + 1) * kb], &qkv[col * 3 * e..], n, t * 3 * e, e, 2 * e, d);
        }
        let att = &mut ws.att[..tok * e];
        kernels::item_attention_train(qkv, att, dm, n, &mut ws.scores);
        lin(h, att, tok, &w.ia_out, Epilogue::Add);
        kernels::layer_norm(h, e);
        mlp(w, dm, tok, h, &mut ws.hid);
    }

    /// One layer for a chunk of `r` test rows, attending to the train K/V in `kv`.
    /// In the last layer only the target token is computed and written to `target`.
    ///
    /// Port of `tabpfn.architectures.base.layer.PerFeatureEncoderLayer.forward` for the test rows (tabpfn
    /// 2.2.1; the `new_x_test` branch of `attn_between_items`, `reuse_first_head_kv=True`).
    #[allow(clippy::too_many_arguments)]
    pub(super) fn test_layer(
        &self,
        w: &Layer,
        dm: &Dims,
        r: usize,
        n_train: usize,
        h: &mut [f32],
        kv: &[f32],
        ws: &mut Workspace,
        last: bool,
        target: &mut [f32],
    ) {
        let Dims { e, t, .. } = *dm;
        let tok = r * t;
        feature_attention(w, dm, r, h, ws, last);
        if last {
            // h now holds the target tokens only: r x E, contiguous.
            let hh = &mut h[..r * e];
            item_attention_test_block(w, dm, r, 1, t - 1, n_train, hh, kv, ws);
            mlp(w, dm, r, hh, &mut ws.hid);
            target.copy_from_slice(hh);
            return;
        }
        item_attention_test_block(w, dm, r, t, 0, n_train, h, kv, ws);
        mlp(w, dm, tok, h, &mut ws.hid);
    }
}

/// `h = LN(h + FeatAttn(h))` for `rows` rows of T tokens. With `target_only`, only the
/// target token of each row is updated and the result is compacted to the front of `h`
/// (rows x E).
///
/// Port of the `attn_between_features` sublayer of `PerFeatureEncoderLayer.forward`:
/// `MultiHeadAttention.forward(add_input=True)` then `tabpfn.architectures.base.layer.LayerNorm.forward`
/// (tabpfn 2.2.1).
fn feature_attention(w: &Layer, dm: &Dims, rows: usize, h: &mut [f32], ws: &mut Workspace, target_only: bool) {
    let Dims { e, t, .. } = *dm;
    // Sub-chunks of rows keep q/k/v, the attention output and the weights in cache.
    let sub = sub_rows(t);
    let mut r0 = 0;
    while r0 < rows {
        let nr = sub.min(rows - r0);
        let tok = nr * t;
        let qkv = &mut ws.qkv[..tok * 3 * e];
        lin(qkv, &h[r0 * t * e..(r0 + nr) * t * e], tok, &w.fa_qkv, Epilogue::Store);
        if !target_only {
            let hs = &mut h[r0 * t * e..(r0 + nr) * t * e];
            let att = &mut ws.att[..tok * e];
            kernels::feature_attention(qkv, att, dm, nr, 0, t, &mut ws.scores);
            lin(hs, att, tok, &w.fa_out, Epilogue::Add);
            kernels::layer_norm(hs, e);
        } else {
            let att = &mut ws.att[..nr * e];
            kernels::feature_attention(qkv, att, dm, nr, t - 1, 1, &mut ws.scores);
            // Compact the target tokens to rows r0.. of the front: the destination lies
            // before this sub-chunk's tokens (or is row i's own first token when r0 = 0)
            // and after the rows compacted so far.
            for i in r0..r0 + nr {
                h.copy_within((i * t + t - 1) * e..(i * t + t) * e, i * e);
            }
            let hh = &mut h[r0 * e..(r0 + nr) * e];
            lin(hh, att, nr, &w.fa_out, Epilogue::Add);
            kernels::layer_norm(hh, e);
        }
        r0 += nr;
    }
}

/// `h = LN(h + ItemAttn(h))` for `r` test rows whose `tq` tokens per row are the token
/// columns `col0..col0+tq`, attending to the train rows' K/V, in sub-chunks of rows.
///
/// Port of the test-row `attn_between_items` sublayer of `PerFeatureEncoderLayer.forward` and its
/// `LayerNorm.forward` (tabpfn 2.2.1).
#[allow(clippy::too_many_arguments)]
fn item_attention_test_block(
    w: &Layer,
    dm: &Dims,
    r: usize,
    tq: usize,
    col0: usize,
    n_train: usize,
    h: &mut [f32],
    kv: &[f32],
    ws: &mut Workspace,
) {
    let e = dm.e;
    let sub = sub_rows(tq);
    let mut r0 = 0;
    while r0 < r {
        let nr = sub.min(r - r0);
        let tok = nr * tq;
        let hs = &mut h[r0 * tq * e..(r0 + nr) * tq * e];
        let q = &mut ws.qkv[..tok * e];
        lin(q, hs, tok, &w.ia_q, Epilogue::Store);
        let att = &mut ws.att[..tok * e];
        item_attention_test(q, att, dm, nr, tq, col0, n_train, kv, &mut ws.scores);
        lin(hs, att, tok, &w.ia_out, Epilogue::Add);
        kernels::layer_norm(hs, e);
        r0 += nr;
    }
}

/// Item attention of test tokens over the train rows' head-0 K/V (every head's query
/// attends to head 0's keys and values): `att_h = softmax(q_h K0^T / sqrt(D)) V0`.
/// `q`: r rows x tq tokens x E (token `i` of a row is column `col0 + i`); `kv`: the
/// [`kv_block`] layout; `att` like `q`.
///
/// Port of `MultiHeadAttention.compute_attention_heads` with the head-0 K/V broadcast by
/// `MultiHeadAttention.broadcast_kv_across_heads` (tabpfn 2.2.1).
#[allow(clippy::too_many_arguments)]
fn item_attention_test(
    q: &[f32],
    att: &mut [f32],
    dm: &Dims,
    r: usize,
    tq: usize,
    col0: usize,
    n_train: usize,
    kv: &[f32],
    scores: &mut [f32],
) {
    let kb = kv_block(n_train, dm.d);
    for i in 0..tq {
        let kvcol = &kv[(col0 + i) * kb..(col0 + i + 1) * kb];
        kernels::item_attention_column(q, att, r, tq * dm.e, i * dm.e, dm.h, dm.d, kvcol, n_train, scores);
    }
}

/// `h = LN(h + MLP(h))`, in sub-chunks of the hidden buffer.
///
/// Port of `tabpfn.architectures.base.mlp.MLP.forward(add_input=True)` (`linear1`, exact GELU, `linear2`)
/// and the following `LayerNorm.forward` of `PerFeatureEncoderLayer.forward` (tabpfn 2.2.1).
fn mlp(w: &Layer, dm: &Dims, tok: usize, h: &mut [f32], hid_buf: &mut [f32]) {
    let Dims { e, hid, .. } = *dm;
    let chunk = (hid_buf.len() / hid).max(1);
    let mut t0 = 0;
    while t0 < tok {
        let n = chunk.min(tok - t0);
        let hh = &mut h[t0 * e..(t0 + n) * e];
        let buf = &mut hid_buf[..n * hid];
        lin(buf, hh, n, &w.mlp1, Epilogue::Gelu);
        lin(hh, buf, n, &w.mlp2, Epilogue::Add);
        kernels::layer_norm(hh, e);
        t0 += n;
    }
}

/// `c (op)= a · B` for `m` contiguous rows of `a` and `c`.
///
/// Reproduces `torch.nn.functional.linear` (torch 2.x, CPU) through [`gemm`].
pub(super) fn lin(c: &mut [f32], a: &[f32], m: usize, b: &PackedB, ep: Epilogue) {
    gemm(c, b.n(), a, b.k(), m, b, ep);
}
