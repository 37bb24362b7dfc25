//! The vocabulary every configuration section validates with: a
//! [`ConfigError`] that names the file and the key, and the range checks
//! (`Checker`) each section's `validate` uses. Each module owns its section
//! (`assets::AssetsConfig`, `scene::CameraConfig`, `fusion::FusionConfig`,
//! ...); `config::Config` combines them into the file.

/// A configuration problem, naming the file and the key.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{file}: cannot read: {reason}")]
    Read {
        /// The file.
        file: String,
        /// Why.
        reason: String,
    },
    /// The file is not valid TOML or does not match the schema.
    #[error("{file}: {message}")]
    Parse {
        /// The file.
        file: String,
        /// The parser's message.
        message: String,
    },
    /// A value is out of range; `key` is its dotted path.
    #[error("{file}: {key}: {message}")]
    Invalid {
        /// The file.
        file: String,
        /// The dotted key, e.g. `camera.tilt_deg`.
        key: String,
        /// What is wrong.
        message: String,
    },
}

/// A validation helper that knows the file being checked.
pub(crate) struct Checker<'a> {
    /// The file named in errors.
    pub file: &'a str,
}

impl Checker<'_> {
    pub fn fail(&self, key: &str, message: impl Into<String>) -> ConfigError {
        ConfigError::Invalid {
            file: self.file.to_string(),
            key: key.to_string(),
            message: message.into(),
        }
    }

    pub fn range(&self, key: &str, r: [f64; 2], lo: f64, hi: f64) -> Result<(), ConfigError> {
        if !(r[0].is_finite() && r[1].is_finite()) {
            return Err(self.fail(key, format!("values must be finite, got {r:?}")));
        }
        if r[0] > r[1] {
            return Err(self.fail(key, format!("minimum {} is larger than maximum {}", r[0], r[1])));
        }
        if r[0] < lo || r[1] > hi {
            return Err(self.fail(key, format!("values must lie within [{lo}, {hi}], got {r:?}")));
        }
        Ok(())
    }

    pub fn positive(&self, key: &str, v: f64) -> Result<(), ConfigError> {
        if v.is_finite() && v > 0.0 {
            Ok(())
        } else {
            Err(self.fail(key, format!("must be a positive number, got {v}")))
        }
    }

    pub fn at_least(&self, key: &str, v: u64, min: u64) -> Result<(), ConfigError> {
        if v >= min {
            Ok(())
        } else {
            Err(self.fail(key, format!("must be at least {min}, got {v}")))
        }
    }
}

/// Whether a value equals its type's default: new keys are left out of
/// serialised configs and scene.json at their defaults, so files written
/// before the keys existed keep their bytes (and their config hashes).
pub fn is_default<T: Default + PartialEq>(v: &T) -> bool {
    *v == T::default()
}
