//! One user seed, split into independent named streams (env resets, noise, minibatches).

/// The seed of stream `name`, item `index`, derived from `seed` (SplitMix64 over a hash
/// of the name; distinct names and indices give unrelated seeds).
pub fn derive(seed: u64, name: &str, index: u64) -> u64 {
    let name_hash = name.bytes().fold(0xcbf2_9ce4_8422_2325_u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x100_0000_01b3)
    });
    let mut z = seed ^ name_hash.rotate_left(17) ^ index.wrapping_mul(0x9e37_79b9_7f4a_7c15);
    for _ in 0..2 {
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^= z >> 31;
    }
    z
}

#[cfg(test)]
mod tests {
    #[test]
    fn streams_differ_and_repeat() {
        let a = super::derive(1, "env", 0);
        assert_eq!(a, super::derive(1, "env", 0));
        assert_ne!(a, super::derive(1, "env", 1));
        assert_ne!(a, super::derive(1, "noise", 0));
        assert_ne!(a, super::derive(2, "env", 0));
    }
}
