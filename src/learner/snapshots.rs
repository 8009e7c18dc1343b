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
//! All slots are allocated up front (device-resident, no allocation during training).

use crate::backend::Backend;

pub struct SnapshotRing<B: Backend> {
    slots: Vec<Vec<B::Buf>>,
    /// The slot the next push writes.
    head: usize,
    /// Filled slots (≤ capacity).
    len: usize,
}

impl<B: Backend> SnapshotRing<B> {
    /// A ring of `capacity` (= K − 1) slots, each holding buffers of the lengths `set_lens`.
    pub fn new(b: &B, capacity: usize, set_lens: &[usize]) -> Self {
        let slots = (0..capacity).map(|_| set_lens.iter().map(|&n| b.alloc(n)).collect()).collect();
        Self { slots, head: 0, len: 0 }
    }

    /// K − 1.
    pub fn capacity(&self) -> usize {
        self.slots.len()
    }

    /// Snapshots held now.
    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Copy `set` into the next slot (overwriting the oldest snapshot once full). No-op when the
    /// capacity is 0 (K = 1).
    pub fn push(&mut self, b: &B, set: &[&B::Buf]) {
        if self.slots.is_empty() {
            return;
        }
        let slot = &mut self.slots[self.head];
        assert_eq!(slot.len(), set.len(), "snapshot set size");
        for (dst, src) in slot.iter_mut().zip(set) {
            b.copy(src, dst);
        }
        self.head = (self.head + 1) % self.slots.len();
        self.len = (self.len + 1).min(self.slots.len());
    }

    /// The held snapshots, most recent first.
    pub fn newest_first(&self) -> impl Iterator<Item = &[B::Buf]> + '_ {
        let cap = self.slots.len();
        (0..self.len).map(move |i| &self.slots[(self.head + cap - 1 - i) % cap][..])
    }

    /// Physical slot `i` (checkpointing) and the `(head, len)` cursor.
    pub fn slot(&self, i: usize) -> &[B::Buf] {
        &self.slots[i]
    }
    pub fn slot_mut(&mut self, i: usize) -> &mut [B::Buf] {
        &mut self.slots[i]
    }
    pub fn cursor(&self) -> (usize, usize) {
        (self.head, self.len)
    }
    /// Restore the cursor (checkpoint load); the slots' contents are restored via `slot_mut`.
    pub fn set_cursor(&mut self, head: usize, len: usize) {
        let cap = self.slots.len();
        assert!(len <= cap && (cap == 0 || head < cap) && (cap > 0 || head == 0), "snapshot cursor out of range");
        self.head = head;
        self.len = len;
    }
}
