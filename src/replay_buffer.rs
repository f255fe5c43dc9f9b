//! Replay buffer: a ring of f32 transitions, uniform sampling with replacement from a
//! seeded RNG (as Fujimoto's `ReplayBuffer.sample`). Memory grows as transitions arrive,
//! up to `capacity`.

use crate::rng::Rng;

#[derive(Clone, Debug, PartialEq)]
pub struct ReplayBuffer {
    pub capacity: usize,
    pub obs_dim: usize,
    pub act_dim: usize,
    /// Next slot to write.
    pub ptr: usize,
    /// Number of valid transitions.
    pub size: usize,
    pub obs: Vec<f32>,
    pub act: Vec<f32>,
    pub reward: Vec<f32>,
    pub next_obs: Vec<f32>,
    /// 1 - terminated (truncation still bootstraps).
    pub not_done: Vec<f32>,
}

/// A sampled mini-batch (row-major arrays).
#[derive(Clone, Debug, Default)]
pub struct Batch {
    pub n: usize,
    pub obs: Vec<f32>,
    pub act: Vec<f32>,
    pub reward: Vec<f32>,
    pub next_obs: Vec<f32>,
    pub not_done: Vec<f32>,
}

impl ReplayBuffer {
    pub fn new(capacity: usize, obs_dim: usize, act_dim: usize) -> ReplayBuffer {
        assert!(capacity > 0);
        ReplayBuffer {
            capacity,
            obs_dim,
            act_dim,
            ptr: 0,
            size: 0,
            obs: Vec::new(),
            act: Vec::new(),
            reward: Vec::new(),
            next_obs: Vec::new(),
            not_done: Vec::new(),
        }
    }

    pub fn len(&self) -> usize {
        self.size
    }
    pub fn is_empty(&self) -> bool {
        self.size == 0
    }

    pub fn push(&mut self, obs: &[f32], act: &[f32], reward: f32, next_obs: &[f32], terminated: bool) {
        assert_eq!(obs.len(), self.obs_dim);
        assert_eq!(next_obs.len(), self.obs_dim);
        assert_eq!(act.len(), self.act_dim);
        let nd = if terminated { 0.0 } else { 1.0 };
        if self.size < self.capacity && self.ptr == self.size {
            self.obs.extend_from_slice(obs);
            self.act.extend_from_slice(act);
            self.reward.push(reward);
            self.next_obs.extend_from_slice(next_obs);
            self.not_done.push(nd);
        } else {
            let (o, a, i) = (self.obs_dim, self.act_dim, self.ptr);
            self.obs[i * o..(i + 1) * o].copy_from_slice(obs);
            self.act[i * a..(i + 1) * a].copy_from_slice(act);
            self.reward[i] = reward;
            self.next_obs[i * o..(i + 1) * o].copy_from_slice(next_obs);
            self.not_done[i] = nd;
        }
        self.ptr = (self.ptr + 1) % self.capacity;
        self.size = (self.size + 1).min(self.capacity);
    }

    /// Sample `n` transitions uniformly with replacement.
    pub fn sample(&self, n: usize, rng: &mut Rng, out: &mut Batch) {
        assert!(self.size > 0, "sample from an empty replay buffer");
        let (o, a) = (self.obs_dim, self.act_dim);
        out.n = n;
        out.obs.clear();
        out.act.clear();
        out.reward.clear();
        out.next_obs.clear();
        out.not_done.clear();
        for _ in 0..n {
            let i = rng.below(self.size as u64) as usize;
            out.obs.extend_from_slice(&self.obs[i * o..(i + 1) * o]);
            out.act.extend_from_slice(&self.act[i * a..(i + 1) * a]);
            out.reward.push(self.reward[i]);
            out.next_obs.extend_from_slice(&self.next_obs[i * o..(i + 1) * o]);
            out.not_done.push(self.not_done[i]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ring_overwrites_oldest_and_samples_uniformly() {
        let mut b = ReplayBuffer::new(4, 1, 1);
        for i in 0..6 {
            b.push(&[i as f32], &[0.0], i as f32, &[i as f32 + 1.0], i == 5);
        }
        assert_eq!(b.len(), 4);
        // slots: 4,5,2,3
        assert_eq!(b.obs, vec![4.0, 5.0, 2.0, 3.0]);
        assert_eq!(b.not_done, vec![1.0, 0.0, 1.0, 1.0]);
        let mut rng = Rng::new(0);
        let mut batch = Batch::default();
        let mut counts = [0usize; 6];
        for _ in 0..1000 {
            b.sample(8, &mut rng, &mut batch);
            assert_eq!(batch.obs.len(), 8);
            for (o, r) in batch.obs.iter().zip(&batch.reward) {
                assert_eq!(o, r, "fields of one transition stay together");
                counts[*o as usize] += 1;
            }
        }
        assert_eq!(counts[0] + counts[1], 0);
        for c in &counts[2..] {
            assert!((1800..2200).contains(c), "{counts:?}");
        }
    }
}
