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
        let (mut state, mut mapped, mut col) = (vec![0.0f64; d], vec![0.0f64; d], vec![0.0f64; d]);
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
            for j in 0..c {
                for (f, v) in col.iter_mut().enumerate() {
                    *v = f64::from(xhat[f * c + j]);
                }
                let y = &mut out[(j * (steps + 1) + t) * d..][..d];
                mt.mul_vec_into(&col, y);
                if let Some(s) = &self.standardization {
                    s.undo(y);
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

impl SavedModel {
    /// The header's kind name (`dae`, `dae_aug`, `edae`).
    pub fn kind_name(&self) -> &'static str {
        self.kind().as_str()
    }
}
