//! A tiny unsigned big integer for automorphism group orders, which overflow `u64` quickly
//! (a star of 25 identical arms already has 25! symmetries). Only what group orders need:
//! multiplication by a machine word, comparison, and decimal printing. Limbs are base 10^9 so
//! printing is trivial and exact.

use std::fmt;

const BASE: u64 = 1_000_000_000;

/// An unsigned integer of any size.
#[derive(Clone, PartialEq, Eq, Hash)]
pub struct BigCount {
    /// Little-endian base-10^9 limbs, no trailing zero limbs (zero is `[]`).
    limbs: Vec<u32>,
}

impl BigCount {
    /// The number one.
    pub fn one() -> Self {
        BigCount { limbs: vec![1] }
    }

    /// From a machine word.
    pub fn from_u64(mut v: u64) -> Self {
        let mut limbs = Vec::new();
        while v > 0 {
            limbs.push((v % BASE) as u32);
            v /= BASE;
        }
        BigCount { limbs }
    }

    /// Multiplies in place by `k`.
    pub fn mul_small(&mut self, k: u64) {
        if k == 0 {
            self.limbs.clear();
            return;
        }
        // k may exceed one limb; split it so every partial product fits in u128.
        let mut carry: u128 = 0;
        for limb in &mut self.limbs {
            let p = u128::from(*limb) * u128::from(k) + carry;
            *limb = (p % u128::from(BASE)) as u32;
            carry = p / u128::from(BASE);
        }
        while carry > 0 {
            self.limbs.push((carry % u128::from(BASE)) as u32);
            carry /= u128::from(BASE);
        }
    }

    /// The value if it fits in a `u64`.
    pub fn to_u64(&self) -> Option<u64> {
        let mut v: u64 = 0;
        for &limb in self.limbs.iter().rev() {
            v = v.checked_mul(BASE)?.checked_add(u64::from(limb))?;
        }
        Some(v)
    }

    /// True for one.
    pub fn is_one(&self) -> bool {
        self.limbs == [1]
    }
}

impl fmt::Display for BigCount {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.limbs.split_last() {
            None => write!(f, "0"),
            Some((top, rest)) => {
                write!(f, "{top}")?;
                for limb in rest.iter().rev() {
                    write!(f, "{limb:09}")?;
                }
                Ok(())
            }
        }
    }
}

impl fmt::Debug for BigCount {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{self}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn factorial_25_prints_exactly() {
        let mut c = BigCount::one();
        for k in 1..=25 {
            c.mul_small(k);
        }
        assert_eq!(c.to_string(), "15511210043330985984000000");
        assert_eq!(c.to_u64(), None);
        let mut d = BigCount::one();
        for k in 1..=20 {
            d.mul_small(k);
        }
        assert_eq!(d.to_u64(), Some(2_432_902_008_176_640_000));
        assert_eq!(BigCount::from_u64(0).to_string(), "0");
        assert_eq!(BigCount::from_u64(1_000_000_000).to_string(), "1000000000");
    }
}
