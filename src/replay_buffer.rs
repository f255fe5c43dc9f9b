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

/// One transition's values.
#[derive(Clone, Debug)]
pub struct Slot {
    obs: Vec<f32>,
    act: Vec<f32>,
    reward: f32,
    next_obs: Vec<f32>,
    not_done: f32,
}

/// What undoes one `push` ([`ReplayBuffer::undo_point`]).
#[derive(Clone, Debug)]
pub struct PushUndo {
    ptr: usize,
    size: usize,
    slot: Option<Slot>,
}

impl PushUndo {
    /// The slot the push writes.
    pub fn slot(&self) -> usize {
        self.ptr
    }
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

    /// What the next `push` will change, for [`ReplayBuffer::undo`]: the counters, and the
    /// slot it overwrites once the buffer is full.
    pub fn undo_point(&self) -> PushUndo {
        let slot = (self.size == self.capacity || self.ptr != self.size).then(|| {
            let (o, a, i) = (self.obs_dim, self.act_dim, self.ptr);
            Slot {
                obs: self.obs[i * o..(i + 1) * o].to_vec(),
                act: self.act[i * a..(i + 1) * a].to_vec(),
                reward: self.reward[i],
                next_obs: self.next_obs[i * o..(i + 1) * o].to_vec(),
                not_done: self.not_done[i],
            }
        });
        PushUndo { ptr: self.ptr, size: self.size, slot }
    }

    /// Undo the `push` that followed `u = undo_point()`.
    pub fn undo(&mut self, u: PushUndo) {
        let (o, a, i) = (self.obs_dim, self.act_dim, u.ptr);
        match u.slot {
            None => {
                self.obs.truncate(i * o);
                self.act.truncate(i * a);
                self.reward.truncate(i);
                self.next_obs.truncate(i * o);
                self.not_done.truncate(i);
            }
            Some(s) => {
                self.obs[i * o..(i + 1) * o].copy_from_slice(&s.obs);
                self.act[i * a..(i + 1) * a].copy_from_slice(&s.act);
                self.reward[i] = s.reward;
                self.next_obs[i * o..(i + 1) * o].copy_from_slice(&s.next_obs);
                self.not_done[i] = s.not_done;
            }
        }
        self.ptr = u.ptr;
        self.size = u.size;
    }

    /// Remove the transition in slot `i` (one that made an update fail, see `Agent::update`).
    /// Not full: the last one moves into its slot (order does not matter to uniform sampling).
    /// Full: the oldest (the next to be overwritten) is copied into it, so the buffer holds
    /// that one twice until the next push replaces the copy at `ptr`.
    pub fn remove(&mut self, i: usize) {
        assert!(i < self.size);
        let (o, a) = (self.obs_dim, self.act_dim);
        let src = if self.size < self.capacity { self.size - 1 } else { self.ptr };
        if src != i {
            self.obs.copy_within(src * o..(src + 1) * o, i * o);
            self.act.copy_within(src * a..(src + 1) * a, i * a);
            self.reward[i] = self.reward[src];
            self.next_obs.copy_within(src * o..(src + 1) * o, i * o);
            self.not_done[i] = self.not_done[src];
        }
        if self.size < self.capacity {
            self.size -= 1;
            self.ptr = self.size;
            self.obs.truncate(self.size * o);
            self.act.truncate(self.size * a);
            self.reward.truncate(self.size);
            self.next_obs.truncate(self.size * o);
            self.not_done.truncate(self.size);
        }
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
