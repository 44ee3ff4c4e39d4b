//! The sets of the certificate: C (initial safe set), U (unsafe set) and D
//! (the whole domain), per environment, with membership tests and seeded
//! uniform samplers; [`viability`] tests whether a state can be kept out of U.
//!
//! Boundary convention: boxes written `[a, b]` are closed, so a state on the
//! edge of C is in C and a state on the edge of the box removed from X to form
//! U is *not* in U. Angles are periodic: membership wraps θ to `[-π, π)`
//! first, so θ and θ + 2π are the same physical state.

pub mod dubins;
pub mod pendulum;
pub mod viability;

use crate::error::{Result, SimError};
use std::fmt;
use std::str::FromStr;

/// Which set.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SetKind {
    /// The initial safe set `C` (the paper's 𝒳_s).
    C,
    /// The unsafe set `U` (the paper's 𝒳_u).
    U,
    /// The whole domain `D` (the state set 𝒳).
    D,
}

impl SetKind {
    /// All three, in the order C, U, D.
    pub const ALL: [SetKind; 3] = [SetKind::C, SetKind::U, SetKind::D];

    /// The set's one-letter name.
    pub fn as_str(&self) -> &'static str {
        match self {
            SetKind::C => "C",
            SetKind::U => "U",
            SetKind::D => "D",
        }
    }
}

impl fmt::Display for SetKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for SetKind {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "C" | "c" => Ok(SetKind::C),
            "U" | "u" => Ok(SetKind::U),
            "D" | "d" => Ok(SetKind::D),
            other => Err(SimError::UnknownSet(other.to_string())),
        }
    }
}

/// Whether `x` lies in the closed interval `[-half, half]`.
pub(crate) fn within(x: f64, half: f64) -> bool {
    (-half..=half).contains(&x)
}

/// Draws from `draw` until `accept` holds; gives up after `max_tries`.
pub(crate) fn rejection<S: Copy>(
    env: &'static str,
    set: SetKind,
    max_tries: usize,
    mut draw: impl FnMut() -> S,
    accept: impl Fn(&S) -> bool,
) -> Result<S> {
    for _ in 0..max_tries {
        let s = draw();
        if accept(&s) {
            return Ok(s);
        }
    }
    Err(SimError::SamplingFailed {
        env,
        set: set.as_str(),
        tries: max_tries,
    })
}

/// Tries allowed to a rejection sampler before it reports failure; every set
/// here covers at least a fifth of its proposal box, so a failure is a bug in
/// the parameters, not bad luck.
pub(crate) const MAX_TRIES: usize = 10_000;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_names() {
        assert_eq!("C".parse::<SetKind>(), Ok(SetKind::C));
        assert_eq!("u".parse::<SetKind>(), Ok(SetKind::U));
        assert_eq!("D".parse::<SetKind>(), Ok(SetKind::D));
        assert!(matches!(
            "X".parse::<SetKind>(),
            Err(SimError::UnknownSet(_))
        ));
    }
}
