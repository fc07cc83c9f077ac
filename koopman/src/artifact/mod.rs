//! A trained model as a self-contained file: everything needed to run it without this project.
//!
//! [`save`] writes a [`TrainedModel`] as a safetensors file ([`container`]) whose JSON [`Header`]
//! holds the model's configuration and sizes, where it came from (the caller's provenance, e.g.
//! the job spec and its config hash), the group and its representation on the state, the
//! isotypic change of basis, the standardisation, the training and test record, and each
//! layer's parameters in two forms:
//! - **structured**: the parameters the eDAE trains, one `Theta_s` (`m_out x m_in`) per irrep
//!   block and endomorphism, and the bias of the trivial subspace, in the model's isotypic
//!   coordinates (for a DAE: one dense block per layer);
//! - **dense**: every layer `y = act(W x + b)` with `W` a plain matrix in the coordinates where its
//!   activation is pointwise: the (standardised) state in the dataset's own coordinates at the
//!   encoder's input and the decoder's output, the group-element basis of the hidden layers, the
//!   latent coordinates around `K`. Any MLP runtime can run this form.
//!
//! [`load`] checks the file (checksums, declared tensors), rebuilds the model from the header,
//! fills its parameters from the structured tensors (every parameter exactly once, bit for
//! bit) and checks that the dense form is the structured form's. A loaded eDAE is exactly
//! equivariant again: it is the same [`Model`] with the same parameters.
//!
//! `inference`: what a loaded [`SavedModel`] does: forecasts from initial states, the test
//! metric on a dataset, the spectrum of `K` per isotypic subspace.
//!
//! No file I/O here: bytes in, bytes out (the callers read and write files).

pub mod checkpoint;
pub mod container;
mod inference;

use std::collections::BTreeMap;

use dha_harmonics::{Group, Representation};
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};

pub use checkpoint::{CHECKPOINT_KIND, PROGRESS_KIND, load_checkpoint, load_progress, save_checkpoint, save_progress};
pub use container::{FORMAT, FORMAT_VERSION, ModelFileError, Tensor, Values, sha256_hex};
pub use inference::SubspaceSpectrum;

use crate::config::{ModelConfig, ModelKind, Precision, build_model};
use crate::data::Standardization;
use crate::error::KoopmanError;
use crate::experiment::TrainedModel;
use crate::model::{InitScheme, Model};
use crate::nn::{Activation, IsoLayout, IsoLinear};
use crate::symmetry::StateSymmetry;

/// The `kind` of a file that holds no Koopman model: the stand-in model of a no-op job (the
/// orchestrator's tests and benchmarks), a payload of a given size.
pub const NOOP_KIND: &str = "noop";

/// What a test of the model measured, and how it was trained: recorded in the header.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Record {
    /// Epochs run.
    pub epochs: u32,
    /// The epoch of the best validation check, whose parameters these are.
    pub best_epoch: u32,
    pub best_val_loss: Option<f64>,
    /// Test windows of `test_horizon + 1` states.
    pub test_horizon: usize,
    pub test_windows: usize,
    /// The paper's metric on the test split: mean over windows and t = 0..=H of `||x_t - x_hat_t||`.
    pub state_pred_loss: Option<f64>,
    /// Mean squared error over test windows, steps and coordinates.
    pub mse: Option<f64>,
    /// The largest `|lambda|` of K.
    pub spectral_radius: Option<f64>,
}

impl Record {
    /// An operator with an eigenvalue of modulus above 1 (beyond rounding): its forecasts grow
    /// without bound.
    pub fn unstable(&self) -> bool {
        self.spectral_radius.is_some_and(is_unstable)
    }
}

/// Whether a spectral radius makes forecasts grow without bound: above 1 by more than rounding.
pub fn is_unstable(spectral_radius: f64) -> bool {
    spectral_radius > 1.0 + 1e-6
}

/// A finite value, or `None` (JSON has no NaN or infinity).
pub fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

/// The sizes given to the model builder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConfigDesc {
    /// `|Z|` asked for (the eDAE rounds it up to whole copies of the state representation).
    pub latent_dim: usize,
    /// The hidden width asked for (the eDAE uses `floor(hidden / |G|)` copies of the regular
    /// representation).
    pub hidden: usize,
    /// Linear maps per encoder and per decoder.
    pub layers: usize,
    pub activation: Activation,
    pub latent_weight: f64,
}

/// The sizes of the model as built.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sizes {
    pub state: usize,
    pub latent: usize,
    pub hidden: usize,
    /// Trained parameters (the structured form).
    pub params: usize,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GroupDesc {
    /// As `dha` names groups (`C10`, `D6`, `K4xC2`), which fixes the element order.
    pub name: String,
    pub order: usize,
    /// The generators, as element indices.
    pub generators: Vec<usize>,
    /// `[order, |X|, |X|]` F64: rho(g) for every element, in the dataset's coordinates.
    pub elements: String,
    /// `[generators, |X|, |X|]` F64: rho of each generator.
    pub generator_images: String,
}

/// One isotypic subspace of a space, in component-major order: coordinate `i` of copy `a` of
/// the irrep is row `rows.0 + i multiplicity + a`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SubspaceDesc {
    pub irrep: String,
    pub irrep_dim: usize,
    pub multiplicity: usize,
    /// `(first row, rows)`.
    pub rows: (usize, usize),
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IsotypicDesc {
    /// `[|X|, |X|]` F64, orthogonal: isotypic coordinates = this matrix times dataset coordinates.
    pub state_basis: String,
    pub state: Vec<SubspaceDesc>,
    /// The latent space's subspaces (the blocks of K).
    pub latent: Vec<SubspaceDesc>,
    /// The hidden spaces' subspaces (eDAE only).
    pub hidden: Vec<SubspaceDesc>,
    /// `[hidden, hidden]` F64 (eDAE only), orthogonal: group-element coordinates = this matrix
    /// times isotypic hidden coordinates; the activations of the structured form act there.
    pub hidden_to_elements: Option<String>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StandardizationDesc {
    /// `[|X|]` F64: the model reads `(x - mean) / std`.
    pub mean: String,
    pub std: String,
}

/// One irrep block of a structured layer (see [`crate::nn::BlockParams`] for the product).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BlockDesc {
    pub irrep: String,
    pub irrep_dim: usize,
    pub m_out: usize,
    pub m_in: usize,
    pub rows_out: (usize, usize),
    pub rows_in: (usize, usize),
    /// Per endomorphism `s`: the nonzero entries `[i, j, value]` of `Psi_s`.
    pub endomorphisms: Vec<Vec<(usize, usize, f64)>>,
    /// Per endomorphism `s`: the tensor holding `Theta_s`, `[m_out, m_in]` F32.
    pub thetas: Vec<String>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BiasDesc {
    /// `(first row, rows)` of the output that carry a bias (the trivial subspace).
    pub rows: (usize, usize),
    /// `[rows]` F32.
    pub tensor: String,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StructuredLayer {
    pub dim_in: usize,
    pub dim_out: usize,
    pub blocks: Vec<BlockDesc>,
    pub bias: Option<BiasDesc>,
    /// Applied to the output after the layer (in the group-element basis for an eDAE), or none.
    pub activation: Option<Activation>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DenseLayer {
    /// `[out, in]` F32.
    pub weight: String,
    /// `[out]` F32.
    pub bias: String,
    pub activation: Option<Activation>,
}

/// The encoder's layers, the Koopman operator and the decoder's layers.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Parts<L> {
    pub encoder: Vec<L>,
    pub koopman: L,
    pub decoder: Vec<L>,
}

/// The JSON header of a saved Koopman model (everything but the tensors).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Header {
    /// The release that wrote the file.
    pub dha_version: String,
    /// `dae`, `dae_aug` or `edae`.
    pub kind: ModelKind,
    /// Where the model came from, as the writer gave it (a job: its spec and config hash).
    pub job: Value,
    pub config: ConfigDesc,
    pub sizes: Sizes,
    /// The precision of the training step's products.
    pub precision: Precision,
    /// Seconds between states.
    pub dt: f64,
    /// `dataset` (DAE, DAE_aug) or `isotypic` (eDAE): the coordinates the structured form reads.
    pub model_coordinates: String,
    pub group: GroupDesc,
    pub isotypic: IsotypicDesc,
    pub standardization: Option<StandardizationDesc>,
    pub record: Record,
    pub structured: Parts<StructuredLayer>,
    pub dense: Parts<DenseLayer>,
}

/// What [`save`] writes besides the model: where it came from and what its test measured.
#[derive(Clone, Debug)]
pub struct SaveInput<'a> {
    pub model: &'a TrainedModel,
    pub record: Record,
    /// The job it came from (opaque here).
    pub job: Value,
    pub dha_version: &'a str,
}

// ---- dense algebra on small row-major f64 matrices ----

/// A row-major matrix.
#[derive(Clone, Debug, PartialEq)]
struct Dense {
    rows: usize,
    cols: usize,
    data: Vec<f64>,
}

impl Dense {
    fn identity(n: usize) -> Dense {
        let mut data = vec![0.0; n * n];
        for i in 0..n {
            data[i * n + i] = 1.0;
        }
        Dense { rows: n, cols: n, data }
    }

    /// From a column-major `rows x cols` slice.
    fn from_col_major(rows: usize, cols: usize, m: &[f64]) -> Dense {
        let mut data = vec![0.0; rows * cols];
        for c in 0..cols {
            for r in 0..rows {
                data[r * cols + c] = m[c * rows + r];
            }
        }
        Dense { rows, cols, data }
    }

    fn transpose(&self) -> Dense {
        let mut data = vec![0.0; self.rows * self.cols];
        for r in 0..self.rows {
            for c in 0..self.cols {
                data[c * self.rows + r] = self.data[r * self.cols + c];
            }
        }
        Dense { rows: self.cols, cols: self.rows, data }
    }

    fn mul(&self, b: &Dense) -> Dense {
        assert_eq!(self.cols, b.rows, "inner dimensions");
        let mut data = vec![0.0; self.rows * b.cols];
        for i in 0..self.rows {
            for k in 0..self.cols {
                let a = self.data[i * self.cols + k];
                if a != 0.0 {
                    for (o, &v) in
                        data[i * b.cols..(i + 1) * b.cols].iter_mut().zip(&b.data[k * b.cols..(k + 1) * b.cols])
                    {
                        *o += a * v;
                    }
                }
            }
        }
        Dense { rows: self.rows, cols: b.cols, data }
    }

    fn mul_vec(&self, v: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; self.rows];
        self.mul_vec_into(v, &mut out);
        out
    }

    /// `out = self v`, each entry summed in column order.
    fn mul_vec_into(&self, v: &[f64], out: &mut [f64]) {
        for (i, o) in out.iter_mut().enumerate().take(self.rows) {
            *o = self.data[i * self.cols..(i + 1) * self.cols].iter().zip(v).map(|(a, b)| a * b).sum();
        }
    }
}

/// A dense layer `y = act(W x + b)`.
#[derive(Clone, Debug, PartialEq)]
struct DenseMap {
    w: Dense,
    b: Vec<f64>,
    activation: Option<Activation>,
}

/// The coordinates a model reads: `M` (model = M dataset) for the eDAE, the identity otherwise.
fn model_map(kind: ModelKind, sym: &StateSymmetry) -> Dense {
    let d = sym.representation().dim();
    match kind {
        ModelKind::Edae => Dense::from_col_major(d, d, sym.to_model()),
        ModelKind::Dae | ModelKind::DaeAug => Dense::identity(d),
    }
}

/// `E`: group-element coordinates of the hidden space = E isotypic coordinates (eDAE).
fn hidden_to_elements(sym: &StateSymmetry, hidden: usize) -> Dense {
    let copies = hidden / sym.order();
    let basis = sym.regular_basis::<f64>(copies);
    let n = basis.dim();
    let id = Dense::identity(n);
    let mut out = vec![0.0; n * n];
    // Feature-major `n x n` in and out: column j is the isotypic unit vector j.
    basis.from_iso(&id.data, &mut out, n);
    Dense { rows: n, cols: n, data: out }
}

/// The dense form of the encoder, K and the decoder of `model` with `params`.
fn dense_form(model: &Model<f32>, kind: ModelKind, sym: &StateSymmetry, params: &[f32]) -> Parts<DenseMap> {
    let m = model_map(kind, sym);
    let e = (kind == ModelKind::Edae).then(|| hidden_to_elements(sym, model.hidden_dim()));
    let iso = |l: &IsoLinear| {
        (Dense::from_col_major(l.dim_out(), l.dim_in(), &l.dense_matrix(params)), l.bias_vector(params))
    };
    let net = |linears: Vec<&IsoLinear>, activation: Activation, input: Option<&Dense>, output: Option<&Dense>| {
        let n = linears.len();
        linears
            .into_iter()
            .enumerate()
            .map(|(i, l)| {
                let (mut w, mut b) = iso(l);
                // Into the layer: the model's coordinates of the state, or the isotypic hidden
                // coordinates from the group-element basis (E is orthogonal: E^T inverts it).
                if i == 0 {
                    if let Some(m) = input {
                        w = w.mul(m);
                    }
                } else if let Some(e) = &e {
                    w = w.mul(&e.transpose());
                }
                let last = i + 1 == n;
                let to = if last { output.cloned() } else { e.clone() };
                if let Some(t) = to {
                    w = t.mul(&w);
                    b = t.mul_vec(&b);
                }
                DenseMap { w, b, activation: (!last).then_some(activation) }
            })
            .collect::<Vec<_>>()
    };
    let act = model.activation();
    let mt = m.transpose();
    let (kw, kb) = iso(model.koopman());
    Parts {
        encoder: net(model.encoder().linears().collect(), act, Some(&m), None),
        koopman: DenseMap { w: kw, b: kb, activation: None },
        decoder: net(model.decoder().linears().collect(), act, None, Some(&mt)),
    }
}

// ---- saving ----

fn subspaces(layout: &IsoLayout) -> Vec<SubspaceDesc> {
    layout
        .blocks()
        .iter()
        .map(|b| SubspaceDesc {
            irrep: layout.irreps().irreps[b.irrep].id.clone(),
            irrep_dim: b.irrep_dim,
            multiplicity: b.mult,
            rows: (b.offset, b.dim()),
        })
        .collect()
}

fn f32s(v: &[f64]) -> Vec<f32> {
    v.iter().map(|&x| x as f32).collect()
}

/// Writes the structured form of one linear map into `tensors`; for a layer without symmetry
/// (one trivial block, the whole map) its tensors are the dense form's, named `dense`.
fn structured_layer(
    l: &IsoLinear,
    params: &[f32],
    name: &str,
    (activation, plain): (Option<Activation>, Option<&DenseLayer>),
    tensors: &mut BTreeMap<String, Tensor>,
    layout: &IsoLayout,
) -> StructuredLayer {
    let blocks = l
        .param_blocks()
        .into_iter()
        .enumerate()
        .map(|(k, b)| {
            let thetas = b
                .thetas
                .iter()
                .enumerate()
                .map(|(s, &off)| {
                    let theta = &params[off..off + b.m_out * b.m_in];
                    // Column-major in the parameters; row-major [m_out, m_in] in the file.
                    let row_major: Vec<f32> =
                        (0..b.m_out).flat_map(|a| (0..b.m_in).map(move |c| theta[c * b.m_out + a])).collect();
                    match plain {
                        Some(dense) => {
                            debug_assert_eq!(tensors[&dense.weight].values, Values::F32(row_major));
                            dense.weight.clone()
                        }
                        None => {
                            let t = format!("structured.{name}.block{k}.theta{s}");
                            tensors.insert(t.clone(), Tensor::f32(vec![b.m_out, b.m_in], row_major));
                            t
                        }
                    }
                })
                .collect();
            BlockDesc {
                irrep: layout.irreps().irreps[b.irrep].id.clone(),
                irrep_dim: b.dim,
                m_out: b.m_out,
                m_in: b.m_in,
                rows_out: b.rows_out,
                rows_in: b.rows_in,
                endomorphisms: b.endomorphisms,
                thetas,
            }
        })
        .collect();
    let bias = l.bias().map(|(r0, len, off)| {
        let tensor = match plain {
            Some(dense) if (r0, len) == (0, l.dim_out()) => dense.bias.clone(),
            _ => {
                let t = format!("structured.{name}.bias");
                tensors.insert(t.clone(), Tensor::f32(vec![len], params[off..off + len].to_vec()));
                t
            }
        };
        BiasDesc { rows: (r0, len), tensor }
    });
    StructuredLayer { dim_in: l.dim_in(), dim_out: l.dim_out(), blocks, bias, activation }
}

fn matrices_tensor(mats: &[&nalgebra::DMatrix<f64>], d: usize) -> Tensor {
    // nalgebra is column-major; the file row-major.
    let data = mats.iter().flat_map(|m| (0..d).flat_map(move |r| (0..d).map(move |c| m[(r, c)]))).collect();
    Tensor::f64(vec![mats.len(), d, d], data)
}

/// The model as a file (see the module documentation). The same input gives the same bytes.
pub fn save(input: &SaveInput<'_>) -> Result<Vec<u8>, KoopmanError> {
    let tm = input.model;
    let kind = tm.config.kind;
    let sym = &tm.symmetry;
    let model = build_model::<f32>(&tm.config, sym)?;
    if model.n_params() != tm.params.len() {
        return Err(KoopmanError::config(
            "model",
            format!("{} parameters for a model of {}", tm.params.len(), model.n_params()),
        ));
    }
    let params = &tm.params;
    let mut tensors = BTreeMap::new();
    let d = sym.representation().dim();

    let dense = dense_form(&model, kind, sym, params);
    let mut dense_layer = |name: String, map: &DenseMap| {
        let (weight, bias) = (format!("dense.{name}.weight"), format!("dense.{name}.bias"));
        tensors.insert(weight.clone(), Tensor::f32(vec![map.w.rows, map.w.cols], f32s(&map.w.data)));
        tensors.insert(bias.clone(), Tensor::f32(vec![map.b.len()], f32s(&map.b)));
        DenseLayer { weight, bias, activation: map.activation }
    };
    let dense_desc = Parts {
        encoder: dense.encoder.iter().enumerate().map(|(i, m)| dense_layer(format!("encoder.{i}"), m)).collect(),
        koopman: dense_layer("koopman".to_owned(), &dense.koopman),
        decoder: dense.decoder.iter().enumerate().map(|(i, m)| dense_layer(format!("decoder.{i}"), m)).collect(),
    };

    let plain = kind != ModelKind::Edae;
    let act = model.activation();
    let enc: Vec<&IsoLinear> = model.encoder().linears().collect();
    let dec: Vec<&IsoLinear> = model.decoder().linears().collect();
    let layout = model.latent_layout();
    let structured = Parts {
        encoder: enc
            .iter()
            .enumerate()
            .map(|(i, l)| {
                let a = (i + 1 < enc.len()).then_some(act);
                let p = plain.then(|| &dense_desc.encoder[i]);
                structured_layer(l, params, &format!("encoder.{i}"), (a, p), &mut tensors, layout)
            })
            .collect(),
        koopman: structured_layer(
            model.koopman(),
            params,
            "koopman",
            (None, plain.then_some(&dense_desc.koopman)),
            &mut tensors,
            layout,
        ),
        decoder: dec
            .iter()
            .enumerate()
            .map(|(i, l)| {
                let a = (i + 1 < dec.len()).then_some(act);
                let p = plain.then(|| &dense_desc.decoder[i]);
                structured_layer(l, params, &format!("decoder.{i}"), (a, p), &mut tensors, layout)
            })
            .collect(),
    };

    let rep = sym.representation();
    let group = sym.group();
    tensors.insert("group.elements".to_owned(), matrices_tensor(&rep.matrices().iter().collect::<Vec<_>>(), d));
    let gens: Vec<&nalgebra::DMatrix<f64>> = group.generators().iter().map(|&g| rep.matrix(g)).collect();
    tensors.insert("group.generators".to_owned(), matrices_tensor(&gens, d));
    let m = Dense::from_col_major(d, d, sym.to_model());
    tensors.insert("isotypic.state_basis".to_owned(), Tensor::f64(vec![d, d], m.data));
    let hidden_to_elements = (kind == ModelKind::Edae).then(|| {
        let e = hidden_to_elements(sym, model.hidden_dim());
        tensors.insert("isotypic.hidden_to_elements".to_owned(), Tensor::f64(vec![e.rows, e.cols], e.data));
        "isotypic.hidden_to_elements".to_owned()
    });
    let hidden_layout = match kind {
        ModelKind::Edae => subspaces(&sym.regular_layout(model.hidden_dim() / sym.order())),
        _ => Vec::new(),
    };
    let standardization = tm.standardization.as_ref().map(|s| {
        tensors.insert("standardization.mean".to_owned(), Tensor::f64(vec![d], s.mean.clone()));
        tensors.insert("standardization.std".to_owned(), Tensor::f64(vec![d], s.std.clone()));
        StandardizationDesc { mean: "standardization.mean".to_owned(), std: "standardization.std".to_owned() }
    });

    let header = Header {
        dha_version: input.dha_version.to_owned(),
        kind,
        job: input.job.clone(),
        config: ConfigDesc {
            latent_dim: tm.config.latent_dim,
            hidden: tm.config.hidden,
            layers: tm.config.layers,
            activation: tm.config.activation,
            latent_weight: tm.latent_weight,
        },
        sizes: Sizes { state: d, latent: model.latent_dim(), hidden: model.hidden_dim(), params: model.n_params() },
        precision: tm.precision,
        dt: tm.dt,
        model_coordinates: if kind == ModelKind::Edae { "isotypic" } else { "dataset" }.to_owned(),
        group: GroupDesc {
            name: group.name().to_owned(),
            order: group.order(),
            generators: group.generators().to_vec(),
            elements: "group.elements".to_owned(),
            generator_images: "group.generators".to_owned(),
        },
        isotypic: IsotypicDesc {
            state_basis: "isotypic.state_basis".to_owned(),
            state: subspaces(sym.state_layout()),
            latent: subspaces(model.latent_layout()),
            hidden: hidden_layout,
            hidden_to_elements,
        },
        standardization,
        record: input.record.clone(),
        structured,
        dense: dense_desc,
    };
    let Value::Object(map) = serde_json::to_value(&header).expect("plain data serialises") else {
        unreachable!("a struct serialises to an object")
    };
    container::write(map, &tensors).map_err(|e| KoopmanError::Numerics(e.to_string()))
}

// ---- loading ----

/// A loaded and checked model file.
#[derive(Clone, Debug)]
pub enum ModelFile {
    Koopman(Box<SavedModel>),
    /// The stand-in model of a no-op job: its header and payload size.
    Noop {
        header: Map<String, Value>,
        payload: usize,
        tensors_sha256: String,
    },
}

impl ModelFile {
    /// The header as written (with its `tensors` declaration).
    pub fn tensors_sha256(&self) -> &str {
        match self {
            ModelFile::Koopman(m) => &m.tensors_sha256,
            ModelFile::Noop { tensors_sha256, .. } => tensors_sha256,
        }
    }
}

/// A Koopman model read back from a file: the same [`Model`] and parameters that were saved.
#[derive(Clone, Debug)]
pub struct SavedModel {
    pub header: Header,
    pub model: Model<f32>,
    pub params: Vec<f32>,
    pub symmetry: StateSymmetry,
    pub standardization: Option<Standardization>,
    pub tensors_sha256: String,
}

fn inconsistent(message: impl Into<String>) -> ModelFileError {
    ModelFileError::Inconsistent(message.into())
}

fn tensor<'a>(
    tensors: &'a BTreeMap<String, Tensor>,
    name: &str,
    shape: &[usize],
) -> Result<&'a Tensor, ModelFileError> {
    let t = tensors
        .get(name)
        .ok_or_else(|| inconsistent(format!("the header names tensor `{name}`, which the file lacks")))?;
    if t.shape != shape {
        return Err(inconsistent(format!(
            "tensor `{name}` has shape {:?}; the header's sizes need {shape:?}",
            t.shape
        )));
    }
    Ok(t)
}

fn f32_tensor<'a>(
    tensors: &'a BTreeMap<String, Tensor>,
    name: &str,
    shape: &[usize],
) -> Result<&'a [f32], ModelFileError> {
    match &tensor(tensors, name, shape)?.values {
        Values::F32(v) => Ok(v),
        _ => Err(inconsistent(format!("tensor `{name}` must be F32"))),
    }
}

fn f64_tensor<'a>(
    tensors: &'a BTreeMap<String, Tensor>,
    name: &str,
    shape: &[usize],
) -> Result<&'a [f64], ModelFileError> {
    match &tensor(tensors, name, shape)?.values {
        Values::F64(v) => Ok(v),
        _ => Err(inconsistent(format!("tensor `{name}` must be F64"))),
    }
}

/// Fills `params` from one structured layer, marking what it wrote.
fn load_layer(
    l: &IsoLinear,
    desc: &StructuredLayer,
    name: &str,
    tensors: &BTreeMap<String, Tensor>,
    (params, written): (&mut [f32], &mut [bool]),
) -> Result<(), ModelFileError> {
    let blocks = l.param_blocks();
    let wrong = |what: String| inconsistent(format!("{name}: {what}"));
    if (desc.dim_in, desc.dim_out) != (l.dim_in(), l.dim_out()) || desc.blocks.len() != blocks.len() {
        return Err(wrong(format!(
            "the header describes a {}x{} map of {} blocks; the model's sizes give {}x{} of {}",
            desc.dim_out,
            desc.dim_in,
            desc.blocks.len(),
            l.dim_out(),
            l.dim_in(),
            blocks.len()
        )));
    }
    let mut put = |off: usize, values: &[f32]| -> Result<(), ModelFileError> {
        for (i, &v) in values.iter().enumerate() {
            if std::mem::replace(&mut written[off + i], true) {
                return Err(wrong(format!("parameter {} is given twice", off + i)));
            }
            params[off + i] = v;
        }
        Ok(())
    };
    for (k, (b, d)) in blocks.iter().zip(&desc.blocks).enumerate() {
        if (b.m_out, b.m_in, b.dim, b.rows_out, b.rows_in) != (d.m_out, d.m_in, d.irrep_dim, d.rows_out, d.rows_in)
            || b.endomorphisms != d.endomorphisms
            || b.thetas.len() != d.thetas.len()
        {
            return Err(wrong(format!("block {k} ({}) is not the model's", d.irrep)));
        }
        for (&off, t) in b.thetas.iter().zip(&d.thetas) {
            let row_major = f32_tensor(tensors, t, &[b.m_out, b.m_in])?;
            let col_major: Vec<f32> =
                (0..b.m_in).flat_map(|c| (0..b.m_out).map(move |a| row_major[a * b.m_in + c])).collect();
            put(off, &col_major)?;
        }
    }
    match (l.bias(), &desc.bias) {
        (None, None) => {}
        (Some((r0, len, off)), Some(d)) if d.rows == (r0, len) => put(off, f32_tensor(tensors, &d.tensor, &[len])?)?,
        _ => return Err(wrong("its bias is not the model's".into())),
    }
    Ok(())
}

fn check_dense(
    name: &str,
    stored: &DenseLayer,
    computed: &DenseMap,
    tensors: &BTreeMap<String, Tensor>,
) -> Result<(), ModelFileError> {
    let w = f32_tensor(tensors, &stored.weight, &[computed.w.rows, computed.w.cols])?;
    let b = f32_tensor(tensors, &stored.bias, &[computed.b.len()])?;
    let scale = computed.w.data.iter().chain(&computed.b).fold(1.0f64, |m, v| m.max(v.abs()));
    let diff = w
        .iter()
        .zip(&computed.w.data)
        .chain(b.iter().zip(&computed.b))
        .map(|(&s, &c)| (f64::from(s) - c).abs())
        .fold(0.0, f64::max);
    if diff > 1e-6 * scale || stored.activation != computed.activation {
        return Err(inconsistent(format!(
            "the dense form of {name} is not its structured form (largest difference {diff:.3e})"
        )));
    }
    Ok(())
}

/// Bounds the sizes the header gives by the values the file holds, before a model of those
/// sizes is built: each is at most the number of values, and so are the squares of the hidden
/// width (an eDAE stores its `hidden x hidden` change of basis, a DAE with a hidden-to-hidden
/// layer its weights) and of the latent dimension (the dense form of K). A genuine file always
/// passes; a crafted one cannot make loading allocate more than its own size justifies.
fn check_sizes(header: &Header, tensors: &BTreeMap<String, Tensor>) -> Result<(), ModelFileError> {
    let values: usize = tensors.values().map(Tensor::len).sum();
    let (c, s) = (&header.config, &header.sizes);
    let square = |n: usize| n.saturating_mul(n);
    let mut sizes = vec![
        ("config.hidden", c.hidden),
        ("config.latent_dim", c.latent_dim),
        ("config.layers", c.layers),
        ("sizes.state", s.state),
        ("sizes.latent", s.latent),
        ("sizes.hidden", s.hidden),
        ("sizes.params", s.params),
        ("sizes.latent squared", square(s.latent)),
    ];
    if c.layers > 2 || header.kind == ModelKind::Edae {
        sizes.push(("sizes.hidden squared", square(s.hidden)));
    }
    for (what, n) in [("sizes.state", s.state), ("sizes.latent", s.latent), ("sizes.hidden", s.hidden)] {
        if n == 0 {
            return Err(inconsistent(format!("the header's {what} is 0")));
        }
    }
    for (what, n) in sizes {
        if n > values {
            return Err(inconsistent(format!(
                "the header's {what} is {n}, more than the {values} values the file holds"
            )));
        }
    }
    Ok(())
}

/// Reads a model file: checks it ([`container::read`]), rebuilds the model, fills and checks its
/// parameters. `limit` refuses files above that many bytes before reading anything.
pub fn load(bytes: &[u8], limit: u64) -> Result<ModelFile, ModelFileError> {
    if bytes.len() as u64 > limit {
        return Err(ModelFileError::TooLarge { size: bytes.len() as u64, limit });
    }
    let c = container::read(bytes)?;
    let mut header = c.header;
    if header.get("kind").and_then(Value::as_str) == Some(CHECKPOINT_KIND) {
        return Err(ModelFileError::NotDha(
            "a training checkpoint, not a model (it resumes a job; it is not run)".into(),
        ));
    }
    if header.get("kind").and_then(Value::as_str) == Some(NOOP_KIND) {
        let payload = c.tensors.get("noop.payload").map_or(0, Tensor::len);
        return Ok(ModelFile::Noop { header, payload, tensors_sha256: c.tensors_sha256 });
    }
    header.remove("tensors");
    let header: Header =
        serde_json::from_value(Value::Object(header)).map_err(|e| inconsistent(format!("header: {e}")))?;
    let t = &c.tensors;
    check_sizes(&header, t)?;
    let d = header.sizes.state;

    let group = Group::parse(&header.group.name).map_err(|e| inconsistent(format!("group: {e}")))?;
    if group.order() != header.group.order || group.generators() != header.group.generators.as_slice() {
        return Err(inconsistent(format!("group {} is not the one its header describes", header.group.name)));
    }
    let elements = f64_tensor(t, &header.group.elements, &[group.order(), d, d])?;
    let mats = elements.chunks_exact(d * d).map(|m| nalgebra::DMatrix::from_row_slice(d, d, m)).collect();
    let rep = Representation::new(&group, mats).map_err(|e| inconsistent(format!("the state representation: {e}")))?;
    let gens = f64_tensor(t, &header.group.generator_images, &[group.generators().len(), d, d])?;
    for (i, &g) in group.generators().iter().enumerate() {
        let stored = &gens[i * d * d..(i + 1) * d * d];
        let m = rep.matrix(g);
        if (0..d * d).any(|k| stored[k] != m[(k / d, k % d)]) {
            return Err(inconsistent(format!("generator {i}'s image is not element {g}'s matrix")));
        }
    }
    let symmetry = StateSymmetry::new(&rep).map_err(|e| inconsistent(format!("the state representation: {e}")))?;
    let basis = f64_tensor(t, &header.isotypic.state_basis, &[d, d])?;
    let m = Dense::from_col_major(d, d, symmetry.to_model());
    let err = basis.iter().zip(&m.data).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    if err > 1e-9 {
        return Err(inconsistent(format!(
            "its isotypic basis differs from the one this release computes for its group (by {err:.2e}): it was written by a release that decomposes differently; use its dense form"
        )));
    }

    let config = ModelConfig {
        kind: header.kind,
        latent_dim: header.config.latent_dim,
        hidden: header.config.hidden,
        layers: header.config.layers,
        activation: header.config.activation,
        init: InitScheme::PAPER,
    };
    let model =
        build_model::<f32>(&config, &symmetry).map_err(|e| inconsistent(format!("model configuration: {e}")))?;
    let built = Sizes {
        state: model.state_dim(),
        latent: model.latent_dim(),
        hidden: model.hidden_dim(),
        params: model.n_params(),
    };
    if built != header.sizes {
        return Err(inconsistent(format!(
            "its configuration builds a model of sizes {built:?}, the header says {:?}",
            header.sizes
        )));
    }
    let enc: Vec<&IsoLinear> = model.encoder().linears().collect();
    let dec: Vec<&IsoLinear> = model.decoder().linears().collect();
    let s = &header.structured;
    if s.encoder.len() != enc.len() || s.decoder.len() != dec.len() {
        return Err(inconsistent(format!(
            "{} encoder and {} decoder layers; the configuration has {} each",
            s.encoder.len(),
            s.decoder.len(),
            enc.len()
        )));
    }
    let mut params = vec![0.0f32; model.n_params()];
    let mut written = vec![false; model.n_params()];
    for (i, (l, desc)) in enc.iter().zip(&s.encoder).enumerate() {
        load_layer(l, desc, &format!("encoder.{i}"), t, (&mut params, &mut written))?;
    }
    load_layer(model.koopman(), &s.koopman, "koopman", t, (&mut params, &mut written))?;
    for (i, (l, desc)) in dec.iter().zip(&s.decoder).enumerate() {
        load_layer(l, desc, &format!("decoder.{i}"), t, (&mut params, &mut written))?;
    }
    if let Some(p) = written.iter().position(|w| !w) {
        return Err(inconsistent(format!("parameter {p} is in no structured tensor")));
    }

    // The dense form's tensors and the hidden change of basis have the model's shapes before
    // the dense form is computed (its sizes are theirs).
    let sd = &header.dense;
    if sd.encoder.len() != enc.len() || sd.decoder.len() != dec.len() {
        return Err(inconsistent("the dense form has another number of layers"));
    }
    let linears = enc.iter().copied().chain([model.koopman()]).chain(dec.iter().copied());
    for (l, d) in linears.zip(sd.encoder.iter().chain([&sd.koopman]).chain(&sd.decoder)) {
        f32_tensor(t, &d.weight, &[l.dim_out(), l.dim_in()])?;
        f32_tensor(t, &d.bias, &[l.dim_out()])?;
    }
    match (&header.isotypic.hidden_to_elements, header.kind) {
        (Some(name), ModelKind::Edae) => {
            f64_tensor(t, name, &[model.hidden_dim(), model.hidden_dim()])?;
        }
        (None, ModelKind::Edae) => return Err(inconsistent("an eDAE's header names no hidden_to_elements tensor")),
        (Some(_), _) => return Err(inconsistent("a model without symmetry has no hidden change of basis")),
        (None, _) => {}
    }
    let computed = dense_form(&model, header.kind, &symmetry, &params);
    let (sd, cd) = (&header.dense, &computed);
    if sd.encoder.len() != cd.encoder.len() || sd.decoder.len() != cd.decoder.len() {
        return Err(inconsistent("the dense form has another number of layers"));
    }
    for (i, (a, b)) in sd.encoder.iter().zip(&cd.encoder).enumerate() {
        check_dense(&format!("encoder.{i}"), a, b, t)?;
    }
    check_dense("koopman", &sd.koopman, &cd.koopman, t)?;
    for (i, (a, b)) in sd.decoder.iter().zip(&cd.decoder).enumerate() {
        check_dense(&format!("decoder.{i}"), a, b, t)?;
    }
    if let Some(name) = &header.isotypic.hidden_to_elements {
        let stored = f64_tensor(t, name, &[model.hidden_dim(), model.hidden_dim()])?;
        let e = hidden_to_elements(&symmetry, model.hidden_dim());
        if stored.iter().zip(&e.data).any(|(a, b)| (a - b).abs() > 1e-9) {
            return Err(inconsistent("its hidden change of basis is not the group's"));
        }
    }
    let standardization = match &header.standardization {
        None => None,
        Some(sd) => {
            let std = f64_tensor(t, &sd.std, &[d])?.to_vec();
            if std.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
                return Err(inconsistent("its standardisation has a scale that is not positive"));
            }
            Some(Standardization { mean: f64_tensor(t, &sd.mean, &[d])?.to_vec(), std })
        }
    };
    Ok(ModelFile::Koopman(Box::new(SavedModel {
        header,
        model,
        params,
        symmetry,
        standardization,
        tensors_sha256: c.tensors_sha256,
    })))
}

/// The stand-in model file of a no-op job: `payload` bytes derived from `seed`, so two runs of one
/// job write the same file.
pub fn save_noop(job: Value, dha_version: &str, payload: usize, seed: u64) -> Result<Vec<u8>, ModelFileError> {
    let mut x = seed ^ 0x9E37_79B9_7F4A_7C15;
    let bytes = (0..payload)
        .map(|_| {
            // splitmix64
            x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = x;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            (z ^ (z >> 31)) as u8
        })
        .collect();
    let mut tensors = BTreeMap::new();
    tensors.insert("noop.payload".to_owned(), Tensor::u8(bytes));
    let mut header = Map::new();
    header.insert("kind".to_owned(), Value::from(NOOP_KIND));
    header.insert("dha_version".to_owned(), Value::from(dha_version));
    header.insert("job".to_owned(), job);
    container::write(header, &tensors)
}

#[cfg(test)]
mod tests;
