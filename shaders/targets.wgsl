// The bootstrap target of the (averaged) soft-Q update, per row: the one place its arithmetic is
// written for the GPU (a library: no entry points, no bindings; `// #include "targets.wgsl"`).
// The CPU twin is `averaged_value_target` / `averaged_twin_q_target` in src/backend/cpu.rs.
//   SAC-v1: y = r + γ·(1 − d)·V̄,                     V̄ = (Σ_k V̄_k(s')) / K
//   SAC-v2: y = r + γ·(1 − d)·(Q̄ − α·log π(a'|s')),  Q̄ = (Σ_k min(Q̄_k1, Q̄_k2)(s', a')) / K
// `acc` is the sum over the K parameter sets in set order (k = 0, 1, …), which each caller
// accumulates from wherever its kernel holds the per-set values; `k` is K as a float.

fn value_target_of(acc: f32, k: f32, r: f32, d: f32, gamma: f32) -> f32 {
    let vbar = acc / k;
    return r + (gamma * (1.0 - d)) * vbar;
}

fn twin_target_of(acc: f32, k: f32, r: f32, d: f32, gamma: f32, alpha: f32, logp2: f32) -> f32 {
    let qbar = acc / k;
    return r + (gamma * (1.0 - d)) * (qbar - alpha * logp2);
}
