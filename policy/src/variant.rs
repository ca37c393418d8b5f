//! The six estimation variants of the paper's section III-C.

use keyest_proto::privileged;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// An explicit estimate the encoder can output, with its privileged truth.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Estimate {
    /// Base linear velocity, 3.
    BaseLinVel,
    /// Foot heightmap, 18.
    FootHeightmap,
    /// Base height, 1.
    BaseHeight,
}

impl Estimate {
    /// The privileged field this estimate is trained against.
    pub fn field(self) -> keyest_proto::Field {
        let i = match self {
            Estimate::BaseLinVel => privileged::BASE_LIN_VEL,
            Estimate::FootHeightmap => privileged::FOOT_HEIGHTMAP,
            Estimate::BaseHeight => privileged::BASE_HEIGHT,
        };
        privileged::FIELDS[i]
    }

    /// Number of values.
    pub fn dim(self) -> usize {
        self.field().len
    }

    pub fn name(self) -> &'static str {
        self.field().name
    }
}

/// One of the paper's six policies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Variant {
    /// Velocity only; no latent, no decoder.
    EstNet,
    /// Velocity + latent.
    Key1,
    /// Velocity + foot heightmap + latent (the paper's proposal).
    Key2,
    /// Velocity + foot heightmap + base height + latent.
    FullEst,
    /// Base height + latent.
    IrrEst,
    /// Latent only.
    Implicit,
}

impl Variant {
    pub const ALL: [Variant; 6] = [
        Variant::EstNet,
        Variant::Key1,
        Variant::Key2,
        Variant::FullEst,
        Variant::IrrEst,
        Variant::Implicit,
    ];

    /// The explicit estimates, in output order.
    pub fn estimates(self) -> &'static [Estimate] {
        use Estimate::*;
        match self {
            Variant::EstNet | Variant::Key1 => &[BaseLinVel],
            Variant::Key2 => &[BaseLinVel, FootHeightmap],
            Variant::FullEst => &[BaseLinVel, FootHeightmap, BaseHeight],
            Variant::IrrEst => &[BaseHeight],
            Variant::Implicit => &[],
        }
    }

    /// Total size of the explicit estimate vector ê.
    pub fn estimate_dim(self) -> usize {
        self.estimates().iter().map(|e| e.dim()).sum()
    }

    /// Does the encoder also output a VAE latent (and train a decoder)?
    pub fn has_latent(self) -> bool {
        self != Variant::EstNet
    }

    pub fn name(self) -> &'static str {
        match self {
            Variant::EstNet => "EstNet",
            Variant::Key1 => "Key1",
            Variant::Key2 => "Key2",
            Variant::FullEst => "FullEst",
            Variant::IrrEst => "IrrEst",
            Variant::Implicit => "Implicit",
        }
    }
}

impl fmt::Display for Variant {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A variant name that is not one of the six.
#[derive(Debug, thiserror::Error)]
#[error("unknown variant {0:?}: expected one of EstNet, Key1, Key2, FullEst, IrrEst, Implicit")]
pub struct UnknownVariant(pub String);

impl FromStr for Variant {
    type Err = UnknownVariant;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Variant::ALL
            .into_iter()
            .find(|v| v.name().eq_ignore_ascii_case(s))
            .ok_or_else(|| UnknownVariant(s.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn estimate_sizes_follow_the_paper() {
        assert_eq!(Variant::EstNet.estimate_dim(), 3);
        assert_eq!(Variant::Key1.estimate_dim(), 3);
        assert_eq!(Variant::Key2.estimate_dim(), 21);
        assert_eq!(Variant::FullEst.estimate_dim(), 22);
        assert_eq!(Variant::IrrEst.estimate_dim(), 1);
        assert_eq!(Variant::Implicit.estimate_dim(), 0);
        assert!(!Variant::EstNet.has_latent());
        assert!(Variant::ALL[1..].iter().all(|v| v.has_latent()));
    }

    #[test]
    fn names_parse_back_and_unknown_ones_are_refused() {
        for v in Variant::ALL {
            assert_eq!(v.name().parse::<Variant>().ok(), Some(v));
        }
        let e = "Key3".parse::<Variant>().unwrap_err().to_string();
        assert!(e.contains("Key3") && e.contains("Key2"));
    }
}
