//! [`Param`] and [`IntParam`]: scenario numbers that are either fixed or a range drawn
//! per episode (domain randomization), with their strict TOML form and their draws.

use std::fmt;

use serde::{de, Deserialize, Deserializer, Serialize, Serializer};

use crate::error::{Check, ConfigError};
use crate::rng::derive_seed;

use super::unit;

/// Seed label of the per-episode draws of range keys.
const DRAW_STREAM: u64 = 0x4452_4157; // "DRAW"

/// FNV-1a of a dotted key name: the label of its per-episode draw.
fn key_label(key: &str) -> u64 {
    key.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// The per-episode uniform in [0, 1) of key `key`.
pub(crate) fn draw_unit(episode_seed: u64, key: &str) -> f64 {
    unit(derive_seed(episode_seed, &[DRAW_STREAM, key_label(key)]))
}

/// A scenario number given either as a fixed value (`key = 0.3`) or as a range
/// (`key = [0.1, 0.5]`) from which each episode draws uniformly.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Param {
    /// The same value in every episode.
    Fixed(f64),
    /// Each episode draws uniformly from [lo, hi).
    Range([f64; 2]),
}

impl Default for Param {
    fn default() -> Self {
        Param::Fixed(0.0)
    }
}

impl Param {
    /// The value in the episode with seed `episode_seed`; `key` is the key's dotted name
    /// (its draw stream). A fixed value is returned as is (bit for bit).
    pub fn draw(&self, episode_seed: u64, key: &str) -> f64 {
        match *self {
            Param::Fixed(v) => v,
            Param::Range([lo, hi]) => lo + (hi - lo) * draw_unit(episode_seed, key),
        }
    }

    /// The largest value any episode can draw.
    pub fn max(&self) -> f64 {
        match *self {
            Param::Fixed(v) => v,
            Param::Range([_, hi]) => hi,
        }
    }

    /// Validates the value (or both ends of the range, and lo ≤ hi) against [lo, hi].
    pub(crate) fn check(&self, ck: &Check, key: &str, lo: f64, hi: f64) -> Result<(), ConfigError> {
        match *self {
            Param::Fixed(v) => ck.range(key, v, lo, hi),
            Param::Range([a, b]) => {
                ck.range(&format!("{key}[0]"), a, lo, hi)?;
                ck.range(&format!("{key}[1]"), b, lo, hi)?;
                if a > b {
                    return Err(ConfigError::invalid(
                        ck.file,
                        key,
                        format!("range [{a}, {b}]: lo must not exceed hi"),
                    ));
                }
                Ok(())
            }
        }
    }
}

impl Serialize for Param {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Param::Fixed(v) => s.serialize_f64(*v),
            Param::Range(r) => r.serialize(s),
        }
    }
}

/// A number, from a TOML float or integer.
struct Num(f64);

impl<'de> Deserialize<'de> for Num {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl de::Visitor<'_> for V {
            type Value = Num;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a number")
            }
            fn visit_f64<E: de::Error>(self, v: f64) -> Result<Num, E> {
                Ok(Num(v))
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<Num, E> {
                Ok(Num(v as f64))
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<Num, E> {
                Ok(Num(v as f64))
            }
        }
        d.deserialize_any(V)
    }
}

/// Reads `[lo, hi]` (exactly two elements) from a sequence.
fn two<'de, T: Deserialize<'de>, A: de::SeqAccess<'de>>(
    mut seq: A,
    exp: &dyn de::Expected,
) -> Result<[T; 2], A::Error> {
    let lo = seq
        .next_element()?
        .ok_or_else(|| de::Error::invalid_length(0, exp))?;
    let hi = seq
        .next_element()?
        .ok_or_else(|| de::Error::invalid_length(1, exp))?;
    if seq.next_element::<de::IgnoredAny>()?.is_some() {
        return Err(de::Error::invalid_length(3, exp));
    }
    Ok([lo, hi])
}

impl<'de> Deserialize<'de> for Param {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> de::Visitor<'de> for V {
            type Value = Param;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a number or a range [lo, hi] of two numbers")
            }
            fn visit_f64<E: de::Error>(self, v: f64) -> Result<Param, E> {
                Ok(Param::Fixed(v))
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<Param, E> {
                Ok(Param::Fixed(v as f64))
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<Param, E> {
                Ok(Param::Fixed(v as f64))
            }
            fn visit_seq<A: de::SeqAccess<'de>>(self, seq: A) -> Result<Param, A::Error> {
                let [Num(lo), Num(hi)] = two(seq, &self)?;
                Ok(Param::Range([lo, hi]))
            }
        }
        d.deserialize_any(V)
    }
}

/// An integer scenario number: fixed (`key = 2`) or a range of integers (`key = [0, 2]`),
/// from which each episode draws uniformly, both ends included.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IntParam {
    /// The same value in every episode.
    Fixed(usize),
    /// Each episode draws uniformly from {lo, …, hi}.
    Range([usize; 2]),
}

impl Default for IntParam {
    fn default() -> Self {
        IntParam::Fixed(0)
    }
}

impl IntParam {
    /// The value in the episode with seed `episode_seed`; `key` is its dotted name.
    pub fn draw(&self, episode_seed: u64, key: &str) -> usize {
        match *self {
            IntParam::Fixed(v) => v,
            IntParam::Range([lo, hi]) => {
                let n = (hi - lo + 1) as f64;
                lo + ((draw_unit(episode_seed, key) * n) as usize).min(hi - lo)
            }
        }
    }

    /// Validates the value (or both ends, and lo ≤ hi) against [lo, hi].
    pub(crate) fn check(
        &self,
        ck: &Check,
        key: &str,
        lo: usize,
        hi: usize,
    ) -> Result<(), ConfigError> {
        match *self {
            IntParam::Fixed(v) => ck.range_usize(key, v, lo, hi),
            IntParam::Range([a, b]) => {
                ck.range_usize(&format!("{key}[0]"), a, lo, hi)?;
                ck.range_usize(&format!("{key}[1]"), b, lo, hi)?;
                if a > b {
                    return Err(ConfigError::invalid(
                        ck.file,
                        key,
                        format!("range [{a}, {b}]: lo must not exceed hi"),
                    ));
                }
                Ok(())
            }
        }
    }
}

impl Serialize for IntParam {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            IntParam::Fixed(v) => s.serialize_u64(*v as u64),
            IntParam::Range([a, b]) => [*a as u64, *b as u64].serialize(s),
        }
    }
}

impl<'de> Deserialize<'de> for IntParam {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> de::Visitor<'de> for V {
            type Value = IntParam;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a non-negative integer or a range [lo, hi] of two")
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<IntParam, E> {
                usize::try_from(v)
                    .map(IntParam::Fixed)
                    .map_err(|_| E::invalid_value(de::Unexpected::Unsigned(v), &self))
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<IntParam, E> {
                usize::try_from(v)
                    .map(IntParam::Fixed)
                    .map_err(|_| E::invalid_value(de::Unexpected::Signed(v), &self))
            }
            fn visit_seq<A: de::SeqAccess<'de>>(self, seq: A) -> Result<IntParam, A::Error> {
                Ok(IntParam::Range(two(seq, &self)?))
            }
        }
        d.deserialize_any(V)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn range_keys_draw_within_bounds_differently_per_seed_identically_per_seed() {
        let p = Param::Range([0.5, 2.5]);
        let q = IntParam::Range([0, 3]);
        let mut seen = [0usize; 4];
        let mut distinct = std::collections::BTreeSet::new();
        for seed in 0..4000u64 {
            let v = p.draw(seed, "realism.wind.gust_std_m_s");
            assert!((0.5..2.5).contains(&v), "{v}");
            assert_eq!(v, p.draw(seed, "realism.wind.gust_std_m_s"));
            distinct.insert(v.to_bits());
            let k = q.draw(seed, "sensing.delay_ticks");
            assert_eq!(k, q.draw(seed, "sensing.delay_ticks"));
            seen[k] += 1;
        }
        assert_eq!(distinct.len(), 4000, "every seed draws its own value");
        // Each of the 4 integers about 1000 times (binomial sd 27): every end is reachable.
        assert!(seen.iter().all(|&c| (850..1150).contains(&c)), "{seen:?}");
        // Two keys draw independently in one episode.
        assert_ne!(p.draw(1, "a"), p.draw(1, "b"));
        assert_eq!(Param::Fixed(0.3).draw(9, "x"), 0.3);
        assert_eq!(IntParam::Fixed(2).draw(9, "x"), 2);
        assert_eq!(Param::Range([1.0, 1.0]).draw(9, "x"), 1.0);
    }

    #[test]
    fn params_parse_from_numbers_and_ranges_strictly() {
        #[derive(Deserialize, Serialize, Debug, PartialEq)]
        struct T {
            a: Param,
            b: IntParam,
        }
        let t: T = toml::from_str("a = 2\nb = [1, 3]").unwrap();
        assert_eq!(
            t,
            T {
                a: Param::Fixed(2.0),
                b: IntParam::Range([1, 3])
            }
        );
        let t: T = toml::from_str("a = [0.5, 1]\nb = 4").unwrap();
        assert_eq!(
            t,
            T {
                a: Param::Range([0.5, 1.0]),
                b: IntParam::Fixed(4)
            }
        );
        let back: T = toml::from_str(&toml::to_string(&t).unwrap()).unwrap();
        assert_eq!(back, t);
        for bad in [
            "a = [1, 2, 3]\nb = 1",
            "a = [1]\nb = 1",
            "a = \"x\"\nb = 1",
            "a = 1\nb = -1",
            "a = 1\nb = 1.5",
        ] {
            assert!(toml::from_str::<T>(bad).is_err(), "{bad}");
        }
    }
}
