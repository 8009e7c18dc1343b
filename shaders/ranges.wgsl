// The ranges of the ranged k order (a library: no entry points, no bindings; `// #include
// "ranges.wgsl"`): a ranged sum of k ≥ KR_MIN_K terms is taken in KR ranges [r·kr, min(k, (r + 1)·kr)),
// kr = ⌈k / KR⌉, each in order, the range sums added in order (dense.wgsl's products and their
// bias columns, reduce.wgsl's col_sum). The host's twin is src/gpu/dense.rs `k_ranges`; its
// constants of the same names are checked equal to these (`gpu::dense` `shader_ranges_are_the_hosts`).

const KR: u32 = 8u;        // the ranges of a ranged sum
const KR_MIN_K: u32 = 64u; // the fewest terms summed in ranges

// The number of ranges a sum of k terms is taken in: KR where `ranged` and k ≥ KR_MIN_K, else 1.
fn range_count(k: u32, ranged: bool) -> u32 {
    return select(1u, KR, ranged && k >= KR_MIN_K);
}
