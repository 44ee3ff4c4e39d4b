//! The one error type of `lcbc-sim`.
//!
//! Every fallible public function returns [`SimError`]; nothing a caller can
//! pass in makes the crate panic.

use thiserror::Error;

/// What went wrong in a simulation, rendering or data-generation call.
/// Non-exhaustive: a later version may add a variant, so a `match` outside
/// this crate needs a `_` arm.
#[derive(Debug, Error, Clone, PartialEq)]
#[non_exhaustive]
pub enum SimError {
    /// The environment name is not one lcbc knows.
    #[error("unknown environment {0:?}: expected \"pendulum\" or \"dubins\"")]
    UnknownEnv(String),
    /// The set name is not one of C, U, D.
    #[error("unknown set {0:?}: expected \"C\" (safe), \"U\" (unsafe) or \"D\" (domain)")]
    UnknownSet(String),
    /// A frame size outside the supported range.
    #[error("frame size {size} is not supported: expected {min} <= size <= {max}")]
    FrameSize {
        /// The size asked for.
        size: usize,
        /// Smallest supported size.
        min: usize,
        /// Largest supported size.
        max: usize,
    },
    /// A buffer or array whose length does not fit the shape it must have.
    #[error("{what}: expected {expected}, got {got}")]
    Shape {
        /// Which argument.
        what: &'static str,
        /// The expected shape, in words.
        expected: String,
        /// What was passed.
        got: String,
    },
    /// A NaN or infinite value where a finite one is required.
    #[error("{what}: element {index} is not finite ({value})")]
    NonFinite {
        /// Which argument.
        what: &'static str,
        /// Flat index of the first offending element.
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// A parameter outside its valid range.
    #[error("invalid parameter {name} = {value}: {reason}")]
    InvalidParam {
        /// Parameter name.
        name: &'static str,
        /// The value given.
        value: f64,
        /// Why it is rejected.
        reason: &'static str,
    },
    /// A parameter key the env does not have.
    #[error("unknown {env} parameter {key:?}: expected one of {}", expected.join(", "))]
    UnknownParam {
        /// The environment.
        env: &'static str,
        /// The key given.
        key: String,
        /// The env's keys.
        expected: Vec<String>,
    },
    /// A parameter value of the wrong JSON type.
    #[error("{env} parameter {key:?} must be {expected}, got {got}")]
    ParamType {
        /// The environment.
        env: &'static str,
        /// The key.
        key: String,
        /// The type it needs, in words.
        expected: &'static str,
        /// The value given, as JSON.
        got: String,
    },
    /// Parameters that are not a JSON object (or not JSON).
    #[error("{env} parameters must be a JSON object, e.g. {{\"dt\": 0.05}}: {reason}")]
    ParamsNotObject {
        /// The environment.
        env: &'static str,
        /// What was given instead.
        reason: String,
    },
    /// A count (episodes, steps, samples) outside its valid range.
    #[error("invalid {name} = {value}: {reason}")]
    InvalidCount {
        /// Which count.
        name: &'static str,
        /// The value given.
        value: usize,
        /// Why it is rejected.
        reason: &'static str,
    },
    /// Rejection sampling could not find members of a set.
    #[error("could not sample set {set} of {env} after {tries} tries")]
    SamplingFailed {
        /// The environment.
        env: &'static str,
        /// The set.
        set: &'static str,
        /// Attempts made.
        tries: usize,
    },
}

/// Short alias used throughout the crate.
pub type Result<T> = std::result::Result<T, SimError>;

/// Checks that every element of `values` is finite, naming `what` in the error.
pub fn ensure_finite(what: &'static str, values: &[f64]) -> Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(index) => Err(SimError::NonFinite {
            what,
            index,
            value: values[index],
        }),
    }
}
