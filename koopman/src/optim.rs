//! Adam (Kingma & Ba), as in PyTorch with its defaults: `beta = (0.9, 0.999)`, `eps = 1e-8`, no
//! weight decay. The optimiser is separate from the model: it owns only its moment estimates.

use crate::real::Real;

#[derive(Clone, Debug)]
pub struct Adam<T> {
    lr: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
    step: u64,
    m: Vec<T>,
    v: Vec<T>,
}

/// What an [`Adam`] carries from one step to the next.
#[derive(Clone, Debug, PartialEq)]
pub struct AdamState<T> {
    pub step: u64,
    pub m: Vec<T>,
    pub v: Vec<T>,
}

impl<T: Real> Adam<T> {
    /// Its moments and step count.
    pub fn state(&self) -> AdamState<T> {
        AdamState { step: self.step, m: self.m.clone(), v: self.v.clone() }
    }

    /// Continues from `state` (of an optimiser of the same size).
    pub fn restore(&mut self, state: &AdamState<T>) {
        assert_eq!(state.m.len(), self.m.len(), "an Adam state of another size");
        self.step = state.step;
        self.m.copy_from_slice(&state.m);
        self.v.copy_from_slice(&state.v);
    }

    pub fn new(n_params: usize, lr: f64) -> Adam<T> {
        Adam {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            step: 0,
            m: vec![T::ZERO; n_params],
            v: vec![T::ZERO; n_params],
        }
    }

    /// Steps taken so far.
    pub fn steps(&self) -> u64 {
        self.step
    }

    /// One update of `params` from `grads`.
    pub fn update(&mut self, params: &mut [T], grads: &[T]) {
        assert_eq!(grads.len(), self.m.len());
        self.update_with(params, faer::Par::Seq, |start, out| out.copy_from_slice(&grads[start..start + out.len()]));
    }

    /// One update, the gradient supplied piece by piece: `grad(start, out)` writes the gradient
    /// of `params[start .. start + out.len()]` into `out`. With `Par::Rayon` the pieces are
    /// spread over the current rayon pool; every element's arithmetic is the same either way.
    pub fn update_with(&mut self, params: &mut [T], par: faer::Par, grad: impl Fn(usize, &mut [T]) + Sync) {
        use rayon::prelude::*;
        const PIECE: usize = 4096;
        assert_eq!(params.len(), self.m.len());
        self.step += 1;
        let t = self.step as i32;
        let bc1 = 1.0 - self.beta1.powi(t);
        let bc2 = 1.0 - self.beta2.powi(t);
        // p -= lr / bc1 * m / (sqrt(v) / sqrt(bc2) + eps), PyTorch's formulation.
        let step_size = T::of(self.lr / bc1);
        let inv_sqrt_bc2 = T::of(1.0 / bc2.sqrt());
        let (b1, b2) = (T::of(self.beta1), T::of(self.beta2));
        let (c1, c2) = (T::of(1.0 - self.beta1), T::of(1.0 - self.beta2));
        let eps = T::of(self.eps);
        let piece = |i: usize, p: &mut [T], m: &mut [T], v: &mut [T]| {
            let mut g = [T::ZERO; PIECE];
            let g = &mut g[..p.len()];
            grad(i * PIECE, g);
            for (((p, &g), m), v) in p.iter_mut().zip(g.iter()).zip(m.iter_mut()).zip(v.iter_mut()) {
                *m = b1 * *m + c1 * g;
                *v = b2 * *v + c2 * g * g;
                *p -= step_size * *m / (v.root() * inv_sqrt_bc2 + eps);
            }
        };
        let (m, v) = (&mut self.m, &mut self.v);
        match par {
            faer::Par::Seq => {
                for (i, ((p, m), v)) in
                    params.chunks_mut(PIECE).zip(m.chunks_mut(PIECE)).zip(v.chunks_mut(PIECE)).enumerate()
                {
                    piece(i, p, m, v);
                }
            }
            _ => params
                .par_chunks_mut(PIECE)
                .zip(m.par_chunks_mut(PIECE))
                .zip(v.par_chunks_mut(PIECE))
                .enumerate()
                .for_each(|(i, ((p, m), v))| piece(i, p, m, v)),
        }
    }
}
