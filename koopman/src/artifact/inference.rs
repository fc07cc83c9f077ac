//! Using a loaded model: forecasts, the test metric on a dataset, the spectrum of `K`.

use faer::Par;
use serde::Serialize;

use super::{SavedModel, model_map};
use crate::par::Threads;

/// States forecast together (one chunk of the networks' products; a task of a threaded forecast).
const FORECAST_CHUNK: usize = 256;
use crate::config::ModelKind;
use crate::data::Dataset;
use crate::error::KoopmanError;
use crate::nn::mat::{feature_major, feature_major_mut};
use crate::nn::{NetWork, Weights};

impl SavedModel {
    pub fn kind(&self) -> ModelKind {
        self.header.kind
    }

    pub fn state_dim(&self) -> usize {
        self.model.state_dim()
    }

    /// Forecasts `steps` steps from each of the `n` states of `x0` (row-major `n x |X|`, in the
    /// dataset's original units): `z_0 = enc(x_0)`, `z_t = K z_{t-1} + b`, `x_t = dec(z_t)`.
    /// Returns `n x (steps + 1) x |X|` values, row-major, `x_0` itself first. The products are
    /// those of the evaluation (f32, sequential), so a forecast repeats exactly.
    pub fn forecast(&self, x0: &[f64], steps: usize) -> Vec<f64> {
        let d = self.state_dim();
        assert!(x0.len().is_multiple_of(d), "whole states");
        let cap = FORECAST_CHUNK.min(x0.len() / d);
        let mut out = vec![0.0f64; x0.len() / d * (steps + 1) * d];
        let dense = self.dense_weights();
        for (x, o) in x0.chunks(FORECAST_CHUNK * d).zip(out.chunks_mut(FORECAST_CHUNK * (steps + 1) * d)) {
            self.forecast_chunk((&dense, cap), x, steps, o);
        }
        out
    }

    /// [`SavedModel::forecast`] on `threads` threads: the states go in chunks of 256, each
    /// computed as the sequential forecast computes it, so the numbers are the same at any
    /// thread count.
    pub fn forecast_on(&self, x0: &[f64], steps: usize, threads: usize) -> Result<Vec<f64>, KoopmanError> {
        use rayon::prelude::*;
        let d = self.state_dim();
        assert!(x0.len().is_multiple_of(d), "whole states");
        if threads <= 1 {
            return Ok(self.forecast(x0, steps));
        }
        let cap = FORECAST_CHUNK.min(x0.len() / d);
        let mut out = vec![0.0f64; x0.len() / d * (steps + 1) * d];
        let dense = self.dense_weights();
        Threads::new(threads)?.install(|_| {
            x0.par_chunks(FORECAST_CHUNK * d)
                .zip(out.par_chunks_mut(FORECAST_CHUNK * (steps + 1) * d))
                .for_each(|(x, o)| self.forecast_chunk((&dense, cap), x, steps, o));
        });
        Ok(out)
    }

    /// The latent states `z = enc(x)` of the `n` states of `x` (row-major `n x |X|`, original
    /// units), row-major `n x |Z|`, in the model's latent coordinates (for the eDAE the isotypic
    /// basis of [`SavedModel::koopman_matrix`] and the spectrum), with the forecast's products.
    pub fn encode(&self, x: &[f64]) -> Vec<f64> {
        let (d, dz) = (self.state_dim(), self.model.latent_dim());
        assert!(x.len().is_multiple_of(d), "whole states");
        let n = x.len() / d;
        let dense = self.dense_weights();
        let w = Weights::new(&self.params, &dense);
        let m = model_map(self.kind(), &self.symmetry);
        let cap = FORECAST_CHUNK.min(n.max(1));
        let mut ws: NetWork<f32> = self.model.encoder().workspace(cap);
        let (mut xb, mut zb) = (vec![0.0f32; d * cap], vec![0.0f32; dz * cap]);
        let (mut state, mut mapped) = (vec![0.0f64; d], vec![0.0f64; d]);
        let mut out = vec![0.0f64; n * dz];
        for c0 in (0..n).step_by(FORECAST_CHUNK) {
            let c = FORECAST_CHUNK.min(n - c0);
            for j in 0..c {
                state.copy_from_slice(&x[(c0 + j) * d..(c0 + j + 1) * d]);
                if let Some(s) = &self.standardization {
                    for ((v, mu), sd) in state.iter_mut().zip(&s.mean).zip(&s.std) {
                        *v = (*v - mu) / sd;
                    }
                }
                m.mul_vec_into(&state, &mut mapped);
                for (f, &v) in mapped.iter().enumerate() {
                    xb[f * c + j] = v as f32;
                }
            }
            self.model.encode(w, feature_major(&xb, d, c), feature_major_mut(&mut zb, dz, c), &mut ws, Par::Seq);
            for j in 0..c {
                for f in 0..dz {
                    out[(c0 + j) * dz + f] = f64::from(zb[f * c + j]);
                }
            }
        }
        out
    }

    /// The states `x = dec(z)` of the `n` latent states of `z` (row-major `n x |Z|`, the
    /// coordinates of [`SavedModel::encode`]), row-major `n x |X|` in original units.
    pub fn decode(&self, z: &[f64]) -> Vec<f64> {
        let (d, dz) = (self.state_dim(), self.model.latent_dim());
        assert!(z.len().is_multiple_of(dz), "whole latent states");
        let n = z.len() / dz;
        let dense = self.dense_weights();
        let w = Weights::new(&self.params, &dense);
        let mt = model_map(self.kind(), &self.symmetry).transpose();
        let cap = FORECAST_CHUNK.min(n.max(1));
        let mut ws: NetWork<f32> = self.model.decoder().workspace(cap);
        let (mut zb, mut xb) = (vec![0.0f32; dz * cap], vec![0.0f32; d * cap]);
        let mut acc = vec![0.0f64; cap];
        let mut out = vec![0.0f64; n * d];
        for c0 in (0..n).step_by(FORECAST_CHUNK) {
            let c = FORECAST_CHUNK.min(n - c0);
            for j in 0..c {
                for f in 0..dz {
                    zb[f * c + j] = z[(c0 + j) * dz + f] as f32;
                }
            }
            self.model.decode(w, feature_major(&zb, dz, c), feature_major_mut(&mut xb, d, c), &mut ws, Par::Seq);
            map_columns(&mt, &xb[..d * c], &mut acc[..c], |j, i, v| out[(c0 + j) * d + i] = v);
            if let Some(s) = &self.standardization {
                for y in out[c0 * d..(c0 + c) * d].chunks_exact_mut(d) {
                    s.undo(y);
                }
            }
        }
        out
    }

    /// The Koopman operator as a dense `|Z| x |Z|` matrix (row-major) and its bias, in the
    /// latent coordinates: `z_{t+1} = K z_t + b`. For the eDAE it is block diagonal over the
    /// latent isotypic subspaces ([`SavedModel::spectrum`]'s `rows`).
    pub fn koopman_matrix(&self) -> (Vec<f64>, Vec<f64>) {
        let k = self.model.koopman();
        let dz = self.model.latent_dim();
        let col_major = k.dense_matrix(&self.params);
        let mut w = vec![0.0; dz * dz];
        for i in 0..dz {
            for j in 0..dz {
                w[i * dz + j] = col_major[j * dz + i];
            }
        }
        (w, k.bias_vector(&self.params))
    }

    /// The latent isotypic blocks of `K`: `(irrep id, first row, rows)` each.
    pub fn koopman_blocks(&self) -> Vec<(String, usize, usize)> {
        let layout = self.model.latent_layout();
        layout.blocks().iter().map(|b| (layout.irreps().irreps[b.irrep].id.clone(), b.offset, b.dim())).collect()
    }

    /// The dense form of the parameters the networks run with.
    fn dense_weights(&self) -> Vec<f32> {
        let mut dense = vec![0.0f32; self.model.n_dense()];
        self.model.expand(&self.params, &mut dense);
        dense
    }

    /// The forecasts of at most [`FORECAST_CHUNK`] states `x0` into `out`, with the dense
    /// weights and work buffers for `cap` states (every chunk of one forecast the same).
    fn forecast_chunk(&self, (dense, cap): (&[f32], usize), x0: &[f64], steps: usize, out: &mut [f64]) {
        let d = self.state_dim();
        assert!(x0.len().is_multiple_of(d), "whole states");
        let c = x0.len() / d;
        if c == 0 {
            return;
        }
        let dz = self.model.latent_dim();
        let m = model_map(self.kind(), &self.symmetry);
        let mt = m.transpose();
        let w = Weights::new(&self.params, dense);
        let (mut enc_ws, mut dec_ws): (NetWork<f32>, NetWork<f32>) =
            (self.model.encoder().workspace(cap), self.model.decoder().workspace(cap));
        let (mut x, mut xhat) = (vec![0.0f32; d * c], vec![0.0f32; d * c]);
        let (mut za, mut zb) = (vec![0.0f32; dz * c], vec![0.0f32; dz * c]);
        let (mut state, mut mapped, mut acc) = (vec![0.0f64; d], vec![0.0f64; d], vec![0.0f64; c]);
        for j in 0..c {
            let xs = &x0[j * d..(j + 1) * d];
            out[j * (steps + 1) * d..][..d].copy_from_slice(xs);
            state.copy_from_slice(xs);
            if let Some(s) = &self.standardization {
                for ((v, mu), sd) in state.iter_mut().zip(&s.mean).zip(&s.std) {
                    *v = (*v - mu) / sd;
                }
            }
            m.mul_vec_into(&state, &mut mapped);
            for (f, &v) in mapped.iter().enumerate() {
                x[f * c + j] = v as f32;
            }
        }
        self.model.encode(w, feature_major(&x, d, c), feature_major_mut(&mut za, dz, c), &mut enc_ws, Par::Seq);
        for t in 1..=steps {
            self.model.advance(w, feature_major(&za, dz, c), feature_major_mut(&mut zb, dz, c), Par::Seq);
            std::mem::swap(&mut za, &mut zb);
            self.model.decode(w, feature_major(&za, dz, c), feature_major_mut(&mut xhat, d, c), &mut dec_ws, Par::Seq);
            map_columns(&mt, &xhat, &mut acc, |j, i, v| out[(j * (steps + 1) + t) * d + i] = v);
            if let Some(s) = &self.standardization {
                for j in 0..c {
                    s.undo(&mut out[(j * (steps + 1) + t) * d..][..d]);
                }
            }
        }
    }

    /// Whether `data` is a dataset this model can be evaluated on: the same state dimension, and
    /// for the eDAE (which reads isotypic coordinates) the same state representation.
    pub fn check_dataset(&self, data: &Dataset) -> Result<(), KoopmanError> {
        if data.state_dim() != self.state_dim() {
            return Err(KoopmanError::config(
                "dataset",
                format!("its states have {} dimensions, the model's {}", data.state_dim(), self.state_dim()),
            ));
        }
        if self.kind() == ModelKind::Edae {
            let (a, b) = (data.symmetry.representation(), self.symmetry.representation());
            let same = a.group().name() == b.group().name()
                && a.matrices().iter().zip(b.matrices()).all(|(x, y)| (x - y).abs().max() <= 1e-9);
            if !same {
                return Err(KoopmanError::config(
                    "dataset",
                    format!(
                        "its symmetry ({}) is not the model's ({}): an eDAE reads states in its own isotypic coordinates",
                        a.group().name(),
                        b.group().name()
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Eigenvalues and eigenvectors (modes, in latent coordinates) of each isotypic block of K.
    pub fn spectrum(&self) -> Result<Vec<SubspaceSpectrum>, KoopmanError> {
        let k = self.model.koopman();
        let w = k.dense_matrix(&self.params);
        let dz = self.model.latent_dim();
        let layout = self.model.latent_layout();
        let mut out = Vec::new();
        for b in layout.blocks() {
            let n = b.dim();
            let block = faer::Mat::<f64>::from_fn(n, n, |i, j| w[(b.offset + j) * dz + b.offset + i]);
            let id = layout.irreps().irreps[b.irrep].id.clone();
            let eig = block
                .eigen()
                .map_err(|e| KoopmanError::Numerics(format!("eigenvectors of the {id} block of K: {e:?}")))?;
            let (u, s) = (eig.U(), eig.S());
            let eigenvalues: Vec<(f64, f64)> = (0..n).map(|i| (s[i].re, s[i].im)).collect();
            let modes = (0..n).map(|i| (0..n).map(|r| (u[(r, i)].re, u[(r, i)].im)).collect()).collect();
            out.push(SubspaceSpectrum { isotypic: id, rows: (b.offset, n), eigenvalues, modes });
        }
        Ok(out)
    }
}

/// The spectrum of one isotypic block of K.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SubspaceSpectrum {
    pub isotypic: String,
    /// `(first row, rows)` of the block in the latent space.
    pub rows: (usize, usize),
    /// `(re, im)`.
    pub eigenvalues: Vec<(f64, f64)>,
    /// `modes[i]`: the eigenvector of eigenvalue `i` (unit norm), over the block's rows, `(re, im)`.
    pub modes: Vec<Vec<(f64, f64)>>,
}

/// `y_j = M x_j` for every column `x_j` of the feature-major `M.cols x c` buffer `x` (`c =
/// acc.len()`), entry `i` handed to `write(j, i, value)`. Each entry is summed in column order
/// from `-0.0`, as `Dense::mul_vec` sums it (so the bits are those of a mat-vec per column), with
/// the columns side by side so the loop runs in vector registers.
fn map_columns(m: &super::Dense, x: &[f32], acc: &mut [f64], mut write: impl FnMut(usize, usize, f64)) {
    let c = acc.len();
    for i in 0..m.rows {
        acc.fill(-0.0);
        for (k, &a) in m.data[i * m.cols..(i + 1) * m.cols].iter().enumerate() {
            for (s, &v) in acc.iter_mut().zip(&x[k * c..(k + 1) * c]) {
                *s += a * f64::from(v);
            }
        }
        for (j, &v) in acc.iter().enumerate() {
            write(j, i, v);
        }
    }
}

impl SavedModel {
    /// What `dha model analyze` reports: the eigenvalues of `K` per isotypic subspace with their
    /// continuous-time growth rates and frequencies, the eigenvectors (modes), the spectral
    /// radius and whether it exceeds 1.
    pub fn spectrum_report(&self) -> Result<serde_json::Value, KoopmanError> {
        use serde_json::json;
        let dt = self.header.dt;
        let spectrum = self.spectrum()?;
        let subspaces: Vec<serde_json::Value> = spectrum
            .iter()
            .map(|s| {
                let eig: Vec<serde_json::Value> = s
                    .eigenvalues
                    .iter()
                    .map(|&(re, im)| {
                        let modulus = re.hypot(im);
                        json!({
                            "re": re, "im": im, "modulus": modulus,
                            // Continuous-time rate and frequency of lambda = exp((sigma + i omega) dt).
                            "growth_rate": modulus.ln() / dt,
                            "frequency_hz": im.atan2(re) / (2.0 * std::f64::consts::PI * dt),
                        })
                    })
                    .collect();
                json!({
                    "isotypic": s.isotypic,
                    "latent_rows": [s.rows.0, s.rows.0 + s.rows.1],
                    "spectral_radius": s.eigenvalues.iter().map(|(re, im)| re.hypot(*im)).fold(0.0, f64::max),
                    "eigenvalues": eig,
                    "modes": s.modes.iter().map(|v| v.iter().map(|&(re, im)| json!([re, im])).collect::<Vec<_>>()).collect::<Vec<_>>(),
                })
            })
            .collect();
        let radius = spectrum.iter().flat_map(|s| &s.eigenvalues).map(|(re, im)| re.hypot(*im)).fold(0.0, f64::max);
        Ok(json!({
            "kind": self.kind_name(),
            "group": self.header.group.name,
            "dt": dt,
            "spectral_radius": radius,
            "unstable": super::is_unstable(radius),
            "modes": "eigenvectors of each isotypic block of K, unit norm, over that block's latent rows; [re, im] per entry",
            "subspaces": subspaces,
        }))
    }

    /// The header's kind name (`dae`, `dae_aug`, `edae`).
    pub fn kind_name(&self) -> &'static str {
        self.kind().as_str()
    }
}
