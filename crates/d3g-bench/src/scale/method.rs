//! The methods the study compares.

use std::fmt;
use std::str::FromStr;

/// A method of the scalability study.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Method {
    /// D3G as in the paper: `gradient-play` forward (Algorithm 3), `network-flow-plain`
    /// backward (Algorithm 2 as printed, sign repaired), `local` gradient (eq. 4–5).
    D3gPaper,
    /// D3G with our distributed fast solvers: `best-response` forward, `block-jacobi`
    /// backward, `full` gradient (one adjoint solve).
    D3gFast,
    /// D3G's centralized reference: `newton` forward, `direct` backward, `full` gradient.
    D3gNewton,
    /// GT-IRL with the dense backward (one dense LU of `A Y = −C`, as the original), forward
    /// by centralized gradient descent.
    GtIrlDense,
    /// GT-IRL with the sparse backward (sparse LU), forward by centralized gradient descent.
    GtIrlSparse,
    /// Inverse KKT: time to its solution (per-robot least squares, no forward solve).
    Ikkt,
}

impl Method {
    /// All methods, in table order.
    pub const ALL: [Method; 6] = [
        Method::D3gPaper,
        Method::D3gFast,
        Method::D3gNewton,
        Method::GtIrlDense,
        Method::GtIrlSparse,
        Method::Ikkt,
    ];

    /// CLI name.
    pub fn name(self) -> &'static str {
        match self {
            Method::D3gPaper => "d3g-paper",
            Method::D3gFast => "d3g-fast",
            Method::D3gNewton => "d3g-newton",
            Method::GtIrlDense => "gt-irl-dense",
            Method::GtIrlSparse => "gt-irl-sparse",
            Method::Ikkt => "ikkt",
        }
    }

    /// What it consists of, for tables.
    pub fn description(self) -> &'static str {
        match self {
            Method::D3gPaper => "gradient-play + network-flow-plain, local gradient",
            Method::D3gFast => "best-response + block-jacobi, full gradient",
            Method::D3gNewton => "newton + direct (sparse LU), full gradient",
            Method::GtIrlDense => "central gradient descent + dense LU of A Y = -C",
            Method::GtIrlSparse => "central gradient descent + sparse LU of A Y = -C",
            Method::Ikkt => "per-robot KKT-residual least squares, no forward solve",
        }
    }

    /// Whether its per-robot steps run as agents exchanging messages (so messages and the
    /// per-robot compute are measured).
    pub fn is_distributed(self) -> bool {
        matches!(self, Method::D3gPaper | Method::D3gFast)
    }
}

impl fmt::Display for Method {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Method::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| {
                format!(
                    "unknown method `{s}`; expected one of {}",
                    Method::ALL.map(Method::name).join(", ")
                )
            })
    }
}
