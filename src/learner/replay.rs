//! The replay ring buffer, resident on the backend (so a GPU run samples and gathers without
//! touching the host).
//!
//! Stores, per transition, `s` (obs_dim floats), `a` (act_dim), `r`, `s'` (obs_dim) and
//! `terminated` (1.0 or 0.0) in five row-major buffers of `capacity` rows. `terminated` is the
//! MDP's termination only: an episode cut by the time limit (truncation) is stored with
//! `terminated = false` and its true final observation as `s'`, so the target bootstraps
//! through it. Rows are written at `head`, wrapping around; once full the oldest rows are
//! overwritten. Minibatch index `i ∈ [0, len)` addresses physical row `i`.

use anyhow::{Result, ensure};

use super::Tensor;
use crate::backend::Backend;

/// `(head, len, pushed)`: the next row written, the rows held, the transitions ever pushed.
pub type ReplayCursor = (usize, usize, u64);

pub struct Replay<B: Backend> {
    pub(crate) obs: B::Buf,
    pub(crate) act: B::Buf,
    pub(crate) rew: B::Buf,
    pub(crate) next_obs: B::Buf,
    pub(crate) term: B::Buf,
    obs_dim: usize,
    act_dim: usize,
    capacity: usize,
    head: usize,
    len: usize,
    pushed: u64,
}

impl<B: Backend> Replay<B> {
    pub fn new(b: &B, capacity: usize, obs_dim: usize, act_dim: usize) -> Self {
        assert!(capacity >= 1 && capacity <= u32::MAX as usize, "replay capacity must be in [1, 2³²)");
        Self {
            obs: b.alloc(capacity * obs_dim),
            act: b.alloc(capacity * act_dim),
            rew: b.alloc(capacity),
            next_obs: b.alloc(capacity * obs_dim),
            term: b.alloc(capacity),
            obs_dim,
            act_dim,
            capacity,
            head: 0,
            len: 0,
            pushed: 0,
        }
    }

    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }
    pub fn capacity(&self) -> usize {
        self.capacity
    }
    /// Transitions held now (≤ capacity).
    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    /// Transitions ever pushed.
    pub fn pushed(&self) -> u64 {
        self.pushed
    }
    /// The physical row the next transition goes to.
    pub fn head(&self) -> usize {
        self.head
    }

    /// Append `n = rew.len()` transitions (row-major `obs`/`next_obs` `n × obs_dim`, `act`
    /// `n × act_dim`). `terminated[i]` must be the env's termination, never its truncation.
    pub fn push(&mut self, b: &B, obs: &[f32], act: &[f32], rew: &[f32], next_obs: &[f32], terminated: &[bool]) {
        let n = rew.len();
        let (o, a) = (self.obs_dim, self.act_dim);
        assert!(
            obs.len() == n * o && next_obs.len() == n * o && act.len() == n * a && terminated.len() == n,
            "replay push: inconsistent lengths"
        );
        let term: Vec<f32> = terminated.iter().map(|&t| if t { 1.0 } else { 0.0 }).collect();
        // Only the last `capacity` of a huge push survive.
        let skip = n.saturating_sub(self.capacity);
        if skip > 0 {
            self.head = (self.head + skip) % self.capacity;
        }
        let mut i = skip;
        while i < n {
            let take = (n - i).min(self.capacity - self.head);
            let h = self.head;
            b.upload(&mut self.obs, h * o, &obs[i * o..(i + take) * o]);
            b.upload(&mut self.act, h * a, &act[i * a..(i + take) * a]);
            b.upload(&mut self.rew, h, &rew[i..i + take]);
            b.upload(&mut self.next_obs, h * o, &next_obs[i * o..(i + take) * o]);
            b.upload(&mut self.term, h, &term[i..i + take]);
            self.head = (h + take) % self.capacity;
            i += take;
        }
        self.len = (self.len + n).min(self.capacity);
        self.pushed += n as u64;
    }

    /// The held rows as named tensors (`replay.obs` `[len, obs_dim]`, `replay.act`,
    /// `replay.rew` `[len]`, `replay.next_obs`, `replay.terminated`), in physical row order,
    /// plus the cursor `(head, len, pushed)`. For checkpoints.
    pub fn state_tensors(&self, b: &B) -> (Vec<Tensor>, ReplayCursor) {
        let l = self.len;
        let take = |buf: &B::Buf, w: usize| {
            let mut v = b.download(buf);
            v.truncate(l * w);
            v
        };
        let t = vec![
            ("replay.obs".to_string(), take(&self.obs, self.obs_dim), vec![l, self.obs_dim]),
            ("replay.act".to_string(), take(&self.act, self.act_dim), vec![l, self.act_dim]),
            ("replay.rew".to_string(), take(&self.rew, 1), vec![l]),
            ("replay.next_obs".to_string(), take(&self.next_obs, self.obs_dim), vec![l, self.obs_dim]),
            ("replay.terminated".to_string(), take(&self.term, 1), vec![l]),
        ];
        (t, (self.head, self.len, self.pushed))
    }

    /// Inverse of [`Replay::state_tensors`] (same capacity and dims).
    pub fn load_state(&mut self, b: &B, tensors: &[Tensor], cursor: ReplayCursor) -> Result<()> {
        let (head, len, pushed) = cursor;
        ensure!(len <= self.capacity && head < self.capacity, "replay cursor out of range");
        let find = |name: &str, w: usize| -> Result<&Vec<f32>> {
            let t = tensors.iter().find(|t| t.0 == name).ok_or_else(|| anyhow::anyhow!("missing tensor {name}"))?;
            ensure!(t.1.len() == len * w, "tensor {name}: {} values, expected {}", t.1.len(), len * w);
            Ok(&t.1)
        };
        let (o, a) = (self.obs_dim, self.act_dim);
        let obs = find("replay.obs", o)?;
        let act = find("replay.act", a)?;
        let rew = find("replay.rew", 1)?;
        let next = find("replay.next_obs", o)?;
        let term = find("replay.terminated", 1)?;
        b.upload(&mut self.obs, 0, obs);
        b.upload(&mut self.act, 0, act);
        b.upload(&mut self.rew, 0, rew);
        b.upload(&mut self.next_obs, 0, next);
        b.upload(&mut self.term, 0, term);
        self.head = head;
        self.len = len;
        self.pushed = pushed;
        Ok(())
    }
}
