//! The Koopman eigenvalues of one saved model as a figure (`dha model analyze --out`), drawn like
//! the sweeps' eigenvalue figures (paper Fig. 3e): the complex plane, one colour per isotypic
//! subspace, the unit circle.

use std::path::Path;

use crate::error::Result;

use crate::Figure;
use crate::data::{Body, EigenChart, FigureSpec};

/// Draws `eigenvalues` (`(re, im, isotypic subspace)`, discrete time with step `dt` seconds) as
/// `<out_dir>/<stem>.png`, `.svg` and `.json`; `what` names the model in the caption.
pub fn eigenvalue_figure(
    out_dir: &Path,
    stem: &str,
    what: &str,
    dt: f64,
    eigenvalues: &[(f64, f64, String)],
) -> Result<Figure> {
    crate::style::register_fonts()?;
    let mut subspaces: Vec<String> = Vec::new();
    let mut values = Vec::new();
    let mut dropped = 0;
    for (re, im, isotypic) in eigenvalues {
        if !(re.is_finite() && im.is_finite()) {
            dropped += 1;
            continue;
        }
        let i = subspaces.iter().position(|s| s == isotypic).unwrap_or_else(|| {
            subspaces.push(isotypic.clone());
            subspaces.len() - 1
        });
        values.push((*re, *im, i));
    }
    let mut subtitle = vec![format!(
        "{} eigenvalues of K (discrete time, dt = {} s); unit circle drawn",
        values.len(),
        crate::draw::format_number(dt)
    )];
    if dropped > 0 {
        subtitle.push(format!("{dropped} non-finite eigenvalues left out"));
    }
    let spec = FigureSpec {
        stem: stem.to_owned(),
        caption: format!("Koopman eigenvalues per isotypic subspace of {what}."),
        title: "Koopman eigenvalues per isotypic subspace".to_owned(),
        subtitle,
        body: Body::Eigen(EigenChart { subspaces, values }),
    };
    crate::write_figure(&spec, out_dir)
}
