//! One `PerFeatureEncoderLayer` (tabpfn 2.2.1, post-norm, no affine layer norms): feature
//! attention within each row, item attention over the train rows (train rows: all heads;
//! test rows: every head's query on head 0's train keys/values,
//! `multiquery_item_attention_for_test_set=True`), MLP with exact GELU.

use super::{LayerW, TchModel};
use tch::Tensor;

/// `torch.nn.functional.layer_norm(x, (E,), eps=1e-5)` without affine parameters.
fn ln(x: &Tensor, e: i64) -> Tensor {
    x.layer_norm([e], None::<&Tensor>, None::<&Tensor>, 1e-5, false)
}

fn sdpa(q: &Tensor, k: &Tensor, v: &Tensor) -> Tensor {
    Tensor::scaled_dot_product_attention::<Tensor>(q, k, v, None, 0.0, false, None, false)
}

impl TchModel {
    /// `h [B, S, T, E]` through one layer; the first `n` rows are the train rows.
    pub(super) fn layer(&self, w: &LayerW, h: &Tensor, n: i64) -> Tensor {
        let (b, s, t, e) = h.size4().expect("h [B, S, T, E]");
        let nh = self.config.nhead as i64;
        let d = e / nh;
        let m = s - n;
        // Feature attention: the T tokens of each row attend to each other.
        let qkv = h.linear::<Tensor>(&w.fa_qkv.view([3 * e, e]), None).view([b * s, t, 3, nh, d]).permute([2, 0, 3, 1, 4]);
        let a = sdpa(&qkv.get(0), &qkv.get(1), &qkv.get(2)); // [BS, H, T, D]
        let a = a.permute([0, 2, 1, 3]).reshape([b, s, t, e]);
        let h = ln(&(h + a.matmul(&w.fa_out.view([e, e]))), e);
        // Item attention, per token column: [B, T, S, E].
        let ht = h.transpose(1, 2);
        let wqkv = w.ia_qkv.view([3 * e, e]);
        let q = ht.linear::<Tensor>(&wqkv.narrow(0, 0, e), None).view([b, t, s, nh, d]).permute([0, 1, 3, 2, 4]);
        let kv = ht.narrow(2, 0, n).linear::<Tensor>(&wqkv.narrow(0, e, 2 * e), None).view([b, t, n, 2, nh, d]);
        let k = kv.select(3, 0).permute([0, 1, 3, 2, 4]); // [B, T, H, N, D]
        let v = kv.select(3, 1).permute([0, 1, 3, 2, 4]);
        let a_train = sdpa(&q.narrow(3, 0, n), &k, &v); // [B, T, H, N, D]
        let a = if m > 0 {
            // Test rows: all heads' queries on head 0's keys/values, as one query set.
            let q_test = q.narrow(3, n, m).reshape([b, t, 1, nh * m, d]);
            let k0 = k.narrow(2, 0, 1); // [B, T, 1, N, D]
            let v0 = v.narrow(2, 0, 1);
            let a_test = sdpa(&q_test, &k0, &v0).view([b, t, nh, m, d]);
            Tensor::cat(&[a_train, a_test], 3)
        } else {
            a_train
        };
        let a = a.permute([0, 1, 3, 2, 4]).reshape([b, t, s, e]).matmul(&w.ia_out.view([e, e])).transpose(1, 2);
        let h = ln(&(h + a), e);
        // MLP.
        let u = h.linear::<Tensor>(&w.mlp1, None).gelu("none").linear::<Tensor>(&w.mlp2, None);
        ln(&(h + u), e)
    }
}
