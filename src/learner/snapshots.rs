//! The snapshot ring of the K averaged estimates.
//!
//! Semantics (design §4): the K parameter sets of the averaged target are ψ̄₁ = the current
//! target network and ψ̄₂…ψ̄_K = the K−1 most recent snapshots held in this ring. A snapshot is
//! pushed every `snapshot_interval` gradient steps; once the ring holds K−1 of them, each push
//! overwrites the oldest. Until it is full the target averages over the sets that exist
//! (1 + [`SnapshotRing::len`] of them). With K = 1 the ring has no slots and a push does nothing,
//! so the target is exactly standard SAC's.
//!
//! A *set* is a list of flat parameter buffers: one (V̄) for SAC-v1, two (Q̄₁, Q̄₂) for SAC-v2.
//! Storage is contiguous per member: member `m` of every slot lives in ONE device buffer
//! ([`SnapshotRing::member`]), slot `i` at elements `[i·len_m, (i+1)·len_m)`, so a backend can
//! evaluate all K sets of the averaged target in one pass over one buffer (the sets are handed
//! to it as `(buffer, offset)` pairs). Everything is allocated up front (device-resident, no
//! allocation during training).

use crate::backend::Backend;

pub struct SnapshotRing<B: Backend> {
    /// One buffer per member, `capacity × lens[m]` elements.
    stacks: Vec<B::Buf>,
    lens: Vec<usize>,
    capacity: usize,
    /// The slot the next push writes.
    head: usize,
    /// Filled slots (≤ capacity).
    len: usize,
}

impl<B: Backend> SnapshotRing<B> {
    /// A ring of `capacity` (= K − 1) slots, each holding members of the lengths `set_lens`.
    pub fn new(b: &B, capacity: usize, set_lens: &[usize]) -> Self {
        let stacks = set_lens.iter().map(|&n| b.alloc(capacity * n)).collect();
        Self { stacks, lens: set_lens.to_vec(), capacity, head: 0, len: 0 }
    }

    /// K − 1.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Snapshots held now.
    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Members per set.
    pub fn members(&self) -> usize {
        self.lens.len()
    }

    /// Copy `set` into the next slot (overwriting the oldest snapshot once full). No-op when the
    /// capacity is 0 (K = 1).
    pub fn push(&mut self, b: &B, set: &[&B::Buf]) {
        if self.capacity == 0 {
            return;
        }
        assert_eq!(self.lens.len(), set.len(), "snapshot set size");
        for (m, src) in set.iter().enumerate() {
            let n = self.lens[m];
            assert!(b.buf_len(src) >= n, "snapshot member {m} shorter than the slot");
            b.copy_cols(1, n, src, n, 0, &mut self.stacks[m], n, self.head * n);
        }
        self.head = (self.head + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
    }

    /// The physical slots of the held snapshots, most recent first.
    pub fn newest_first(&self) -> impl Iterator<Item = usize> + '_ {
        let cap = self.capacity;
        (0..self.len).map(move |i| (self.head + cap - 1 - i) % cap)
    }

    /// Member `m` of physical slot `slot` as `(buffer, element offset)`, the form the averaged
    /// targets take.
    pub fn at(&self, slot: usize, m: usize) -> (&B::Buf, usize) {
        assert!(slot < self.capacity, "snapshot slot {slot} out of range");
        (&self.stacks[m], slot * self.lens[m])
    }

    /// The whole buffer of member `m` (all slots).
    pub fn member(&self, m: usize) -> &B::Buf {
        &self.stacks[m]
    }

    /// Read physical slot `slot` back, one vector per member (checkpointing, tests).
    pub fn download_slot(&self, b: &B, slot: usize) -> Vec<Vec<f32>> {
        assert!(slot < self.capacity, "snapshot slot {slot} out of range");
        (0..self.lens.len())
            .map(|m| {
                let n = self.lens[m];
                b.download(&self.stacks[m])[slot * n..(slot + 1) * n].to_vec()
            })
            .collect()
    }

    /// Overwrite member `m` of physical slot `slot` (checkpoint load).
    pub fn upload_member(&mut self, b: &B, slot: usize, m: usize, data: &[f32]) {
        assert!(slot < self.capacity, "snapshot slot {slot} out of range");
        assert_eq!(data.len(), self.lens[m], "snapshot member {m} length");
        b.upload(&mut self.stacks[m], slot * self.lens[m], data);
    }

    /// Element count of member `m`.
    pub fn member_len(&self, m: usize) -> usize {
        self.lens[m]
    }

    /// The `(head, len)` cursor.
    pub fn cursor(&self) -> (usize, usize) {
        (self.head, self.len)
    }
    /// Restore the cursor (checkpoint load); the slots' contents via [`SnapshotRing::upload_member`].
    pub fn set_cursor(&mut self, head: usize, len: usize) {
        let cap = self.capacity;
        assert!(len <= cap && (cap == 0 || head < cap) && (cap > 0 || head == 0), "snapshot cursor out of range");
        self.head = head;
        self.len = len;
    }
}
