//! Finite groups, their real irreducible representations, isotypic decompositions and
//! equivariant linear maps (`dha_harmonics`), with the numbers `dha analyze` prints.

use dha_harmonics::{Group as HGroup, HomSpace, IsotypicDecomposition, Representation as HRep, Robot};
use nalgebra::DMatrix;
use numpy::PyArrayDyn;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::arrays::{floats, matrices, matrices_to_numpy, matrix_to_numpy, to_numpy};
use crate::errors::{Error, Kind};

/// A finite group: cyclic ``C<n>``, dihedral ``D<n>`` (order 2n), ``K4``, and direct products
/// such as ``K4xC2`` or ``C2xD3``. Elements are indices ``0 .. order`` (0 the identity), in
/// the order of ``elements`` (their words in the generators), the order a dataset's
/// ``elements`` matrices follow.
#[pyclass(module = "dha", name = "Group", frozen)]
#[derive(Clone)]
pub struct Group {
    pub(crate) inner: HGroup,
}

#[pymethods]
impl Group {
    /// The group a name names (``"C5"``, ``"D4"``, ``"K4xC2"``); raises ValueError for a name
    /// that names none.
    #[new]
    fn new(name: &str) -> PyResult<Group> {
        let inner = HGroup::parse(name).map_err(Error::from)?;
        inner.irreps().map_err(Error::from)?;
        Ok(Group { inner })
    }

    /// Its name (``"K4xC2"``).
    #[getter]
    fn name(&self) -> String {
        self.inner.name().to_owned()
    }

    /// The number of elements.
    #[getter]
    fn order(&self) -> usize {
        self.inner.order()
    }

    /// Every element as a word in the generators (``"e"``, ``"r^2"``, ``"r^1 s"``), by index.
    #[getter]
    fn elements(&self) -> Vec<String> {
        self.inner.element_words().unwrap_or_else(|| (0..self.inner.order()).map(|g| format!("g{g}")).collect())
    }

    /// The generators' element indices, in the order of ``generator_names`` (the order of a
    /// dataset's ``generators`` matrices).
    #[getter]
    fn generators(&self) -> Vec<usize> {
        self.inner.generators().to_vec()
    }

    /// The generators' names (``r``, ``s``; ``r1, r2, r3`` for ``K4xC2``).
    #[getter]
    fn generator_names(&self) -> Vec<String> {
        self.inner
            .generator_names()
            .unwrap_or_else(|| self.inner.generators().iter().map(|g| format!("g{g}")).collect())
    }

    /// The real irreducible representations, the trivial one first.
    #[getter]
    fn irreps(&self) -> PyResult<Vec<Irrep>> {
        let irreps = self.inner.irreps().map_err(Error::from)?;
        Ok((0..irreps.len()).map(|k| Irrep { group: self.inner.clone(), index: k }).collect())
    }

    /// The element ``a b``.
    fn compose(&self, a: usize, b: usize) -> PyResult<usize> {
        self.check(a)?;
        self.check(b)?;
        Ok(self.inner.compose(a, b))
    }

    /// The element ``a^-1``.
    fn inverse(&self, a: usize) -> PyResult<usize> {
        self.check(a)?;
        Ok(self.inner.inverse(a))
    }

    /// The Cayley table: ``[order, order]`` integers, entry ``(a, b)`` the element ``a b``.
    fn cayley_table(&self) -> Vec<Vec<usize>> {
        let n = self.inner.order();
        (0..n).map(|a| (0..n).map(|b| self.inner.compose(a, b)).collect()).collect()
    }

    /// The character table as a pandas DataFrame: one row per irrep (by id), one column per
    /// element (by word), the trace of each irrep's matrix.
    fn character_table<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let irreps = self.inner.irreps().map_err(Error::from)?;
        let n = self.inner.order();
        let values: Vec<f64> = irreps.iter().flat_map(|k| k.characters().iter().copied()).collect();
        let table = to_numpy(py, &[irreps.len(), n], values)?;
        let kwargs = PyDict::new(py);
        kwargs.set_item("index", irreps.iter().map(|k| k.id().to_owned()).collect::<Vec<_>>())?;
        kwargs.set_item("columns", self.elements())?;
        py.import("pandas")?.getattr("DataFrame")?.call((table,), Some(&kwargs))
    }

    /// The regular representation (``order`` dimensions, a permutation of the elements).
    fn regular(&self) -> PyResult<Representation> {
        Ok(Representation { inner: HRep::regular(&self.inner).map_err(Error::from)? })
    }

    fn __repr__(&self) -> String {
        format!("Group({:?}, order {})", self.inner.name(), self.inner.order())
    }

    fn __eq__(&self, other: &Group) -> bool {
        self.inner == other.inner
    }
}

impl Group {
    fn check(&self, g: usize) -> Result<(), Error> {
        if g < self.inner.order() {
            Ok(())
        } else {
            Err(Error::arg(
                "element",
                format!("{g} is not an element of {} (0 .. {})", self.inner.name(), self.inner.order()),
            ))
        }
    }
}

/// A real irreducible representation of a group.
#[pyclass(module = "dha", name = "Irrep", frozen)]
pub struct Irrep {
    group: HGroup,
    index: usize,
}

impl Irrep {
    fn get(&self) -> &dha_harmonics::Irrep {
        &self.group.irreps().expect("checked when the group was made")[self.index]
    }
}

#[pymethods]
impl Irrep {
    /// Its id (``"C5:0"`` the trivial one).
    #[getter]
    fn id(&self) -> String {
        self.get().id().to_owned()
    }

    /// Its dimension.
    #[getter]
    fn dim(&self) -> usize {
        self.get().dim()
    }

    /// ``"real"``, ``"complex"`` or ``"quaternionic"``: the type of its endomorphism algebra.
    #[getter]
    fn r#type(&self) -> &'static str {
        self.get().kind().as_str()
    }

    /// Its index among the group's irreps.
    #[getter]
    fn index(&self) -> usize {
        self.index
    }

    /// Its character: the trace of each element's matrix.
    #[getter]
    fn characters<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        to_numpy(py, &[self.group.order()], self.get().characters().to_vec())
    }

    /// ``[order, dim, dim]``: each element's matrix.
    #[getter]
    fn matrices<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        matrices_to_numpy(py, self.get().matrices())
    }

    fn __repr__(&self) -> String {
        let k = self.get();
        format!("Irrep({:?}, dim {}, {})", k.id(), k.dim(), k.kind().as_str())
    }
}

/// An orthogonal representation of a finite group on ``dim`` coordinates.
#[pyclass(module = "dha", name = "Representation", frozen)]
#[derive(Clone)]
pub struct Representation {
    pub(crate) inner: HRep,
}

#[pymethods]
impl Representation {
    /// The representation of ``group`` whose generators act by ``matrices`` (``[k, d, d]``, in
    /// the order of ``Group.generator_names``): checked orthogonal and a homomorphism.
    #[staticmethod]
    fn from_generators(group: &Bound<'_, PyAny>, matrices: &Bound<'_, PyAny>) -> PyResult<Representation> {
        let g = group_of(group)?;
        let mats = self::matrices(matrices, "matrices")?;
        Ok(Representation { inner: HRep::from_generators(&g, &mats).map_err(Error::from)? })
    }

    /// The representation of ``group`` with every element's matrix given (``[order, d, d]``, in
    /// the order of ``Group.elements``).
    #[staticmethod]
    fn from_elements(group: &Bound<'_, PyAny>, matrices: &Bound<'_, PyAny>) -> PyResult<Representation> {
        let g = group_of(group)?;
        let mats = self::matrices(matrices, "matrices")?;
        Ok(Representation { inner: HRep::new(&g, mats).map_err(Error::from)? })
    }

    /// The group the orthogonal ``matrices`` (``[k, d, d]``) generate, recognised as a named
    /// group when it is one, and its representation.
    #[staticmethod]
    #[pyo3(signature = (matrices, max_order=4096))]
    fn generated_by(matrices: &Bound<'_, PyAny>, max_order: usize) -> PyResult<Representation> {
        let mats = self::matrices(matrices, "matrices")?;
        Ok(Representation { inner: HRep::generated_by(&mats, max_order).map_err(Error::from)? })
    }

    /// The regular representation of ``group``.
    #[staticmethod]
    fn regular(group: &Bound<'_, PyAny>) -> PyResult<Representation> {
        Ok(Representation { inner: HRep::regular(&group_of(group)?).map_err(Error::from)? })
    }

    /// A built-in robot's state representation under one of its symmetry groups
    /// (``robot("mini_cheetah", "K4xC2")``: the 46-dimensional state, as ``dha analyze rep``).
    #[staticmethod]
    #[pyo3(signature = (name="mini_cheetah", group="K4xC2"))]
    fn robot(name: &str, group: &str) -> PyResult<Representation> {
        let robot = Robot::builtin(name).map_err(Error::from)?;
        Ok(Representation { inner: robot.representation(group).map_err(Error::from)?.clone() })
    }

    /// The direct sum of representations of one group.
    #[staticmethod]
    fn direct_sum(parts: Vec<PyRef<'_, Representation>>) -> PyResult<Representation> {
        Ok(Representation { inner: HRep::direct_sum(parts.iter().map(|p| &p.inner)).map_err(Error::from)? })
    }

    /// The group it represents.
    #[getter]
    fn group(&self) -> Group {
        Group { inner: self.inner.group().clone() }
    }

    /// The number of coordinates it acts on.
    #[getter]
    fn dim(&self) -> usize {
        self.inner.dim()
    }

    /// ``[order, dim, dim]``: each element's matrix.
    #[getter]
    fn matrices<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        matrices_to_numpy(py, self.inner.matrices())
    }

    /// Its character: the trace of each element's matrix.
    #[getter]
    fn character<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        to_numpy(py, &[self.inner.group().order()], self.inner.character())
    }

    /// ``{irrep id: multiplicity}`` of every irrep (zero included), in the group's irrep order.
    #[getter]
    fn multiplicities<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let m = self.inner.multiplicities().map_err(Error::from)?;
        let irreps = self.inner.group().irreps().map_err(Error::from)?;
        let d = PyDict::new(py);
        for (k, m) in irreps.iter().zip(m) {
            d.set_item(k.id(), m)?;
        }
        Ok(d)
    }

    /// Its isotypic decomposition: the orthogonal change of basis ``Q`` with ``Q.T @ rho(g) @ Q``
    /// the direct sum of ``I_m (x) psi_k(g)`` over the isotypic subspaces (trivial first).
    fn decompose(&self, py: Python<'_>) -> PyResult<Decomposition> {
        let rep = self.inner.clone();
        let inner = py.detach(move || IsotypicDecomposition::new(&rep)).map_err(Error::from)?;
        Ok(Decomposition { inner })
    }

    fn __repr__(&self) -> String {
        format!("Representation(group {:?}, dim {})", self.inner.group().name(), self.inner.dim())
    }
}

/// A group from a ``Group`` or its name.
fn group_of(obj: &Bound<'_, PyAny>) -> Result<HGroup, Error> {
    if let Ok(g) = obj.cast::<Group>() {
        return Ok(g.get().inner.clone());
    }
    let name: String = obj.extract().map_err(|_| Error::arg("group", "expected a dha.Group or a group name"))?;
    let g = HGroup::parse(&name)?;
    g.irreps()?;
    Ok(g)
}

/// The isotypic decomposition of a representation.
#[pyclass(module = "dha", name = "Decomposition", frozen)]
pub struct Decomposition {
    pub(crate) inner: IsotypicDecomposition,
}

#[pymethods]
impl Decomposition {
    /// The orthogonal change of basis ``[dim, dim]``: its columns are the isotypic basis.
    #[getter]
    #[allow(non_snake_case)]
    fn Q<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        matrix_to_numpy(py, self.inner.q())
    }

    /// ``{irrep id: multiplicity}`` of the irreps present, trivial first.
    #[getter]
    fn multiplicities<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for (k, m) in self.counts() {
            d.set_item(k, m)?;
        }
        Ok(d)
    }

    /// The isotypic subspaces in order: ``irrep``, ``irrep_dim``, ``multiplicity``, ``dim`` and
    /// the coordinate range ``start:end`` of each in the isotypic basis.
    #[getter]
    fn subspaces<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyDict>>> {
        let irreps = self.inner.irreps();
        self.inner
            .subspaces()
            .iter()
            .map(|s| {
                let d = PyDict::new(py);
                d.set_item("irrep", irreps[s.irrep()].id())?;
                d.set_item("irrep_dim", s.irrep_dim())?;
                d.set_item("multiplicity", s.multiplicity())?;
                d.set_item("dim", s.dim())?;
                d.set_item("start", s.range().start)?;
                d.set_item("end", s.range().end)?;
                Ok(d)
            })
            .collect()
    }

    /// The largest entry of ``|Q.T rho(g) Q - block form|`` over every ``g``, and of ``|Q.T Q -
    /// I|`` (``dha analyze``'s ``max_error``).
    #[getter]
    fn max_error(&self) -> f64 {
        self.inner.max_error()
    }

    /// ``Q.T @ rho(g) @ Q`` for element ``g``: block diagonal.
    fn block_form<'py>(&self, py: Python<'py>, g: usize) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let order = self.inner.representation().group().order();
        if g >= order {
            return Err(Error::arg("g", format!("{g} is not an element (0 .. {order})")).into());
        }
        matrix_to_numpy(py, &self.inner.block_form(g))
    }

    /// The orthogonal projector onto isotypic subspace ``i`` (in the original coordinates).
    fn projector<'py>(&self, py: Python<'py>, i: usize) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let n = self.inner.subspaces().len();
        if i >= n {
            return Err(Error::arg("i", format!("{i} is not a subspace (0 .. {n})")).into());
        }
        matrix_to_numpy(py, &self.inner.projector(i))
    }

    /// The representation it decomposes.
    #[getter]
    fn representation(&self) -> Representation {
        Representation { inner: self.inner.representation().clone() }
    }

    fn __repr__(&self) -> String {
        let m: Vec<String> = self.counts().iter().map(|(k, m)| format!("{k} x{m}")).collect();
        format!("Decomposition({}; max_error {:.1e})", m.join(", "), self.inner.max_error())
    }
}

impl Decomposition {
    /// `(irrep id, multiplicity)` of each isotypic subspace, in order.
    fn counts(&self) -> Vec<(String, usize)> {
        let irreps = self.inner.irreps();
        self.inner.subspaces().iter().map(|s| (irreps[s.irrep()].id().to_owned(), s.multiplicity())).collect()
    }
}

/// The equivariant linear maps ``W`` with ``W rho_in(g) = rho_out(g) W`` for every ``g``:
/// ``dim`` of them in a basis (``basis()``, ``[dim, d_out, d_in]``, orthonormal in the
/// Frobenius inner product up to the endomorphism scaling), and the orthogonal projection of any
/// matrix onto them (``project``, the group average of ``rho_out(g) W rho_in(g).T``).
#[pyclass(module = "dha", name = "EquivariantMaps", frozen)]
pub struct EquivariantMaps {
    inner: HomSpace,
}

#[pymethods]
impl EquivariantMaps {
    #[new]
    fn new(py: Python<'_>, rep_in: &Representation, rep_out: &Representation) -> PyResult<EquivariantMaps> {
        let (a, b) = (rep_in.inner.clone(), rep_out.inner.clone());
        let inner = py
            .detach(move || -> dha_harmonics::Result<HomSpace> {
                HomSpace::new(&IsotypicDecomposition::new(&a)?, &IsotypicDecomposition::new(&b)?)
            })
            .map_err(Error::from)?;
        Ok(EquivariantMaps { inner })
    }

    /// The number of free parameters: ``sum_k m_out m_in S_k``.
    #[getter]
    fn dim(&self) -> usize {
        self.inner.num_params()
    }

    /// ``[dim, d_out, d_in]``: the matrix of each parameter.
    fn basis<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let basis = self.inner.basis();
        if basis.is_empty() {
            return to_numpy(py, &[0, self.inner.dim_out(), self.inner.dim_in()], Vec::new());
        }
        matrices_to_numpy(py, &basis)
    }

    /// The orthogonal projection of ``w`` (``[d_out, d_in]``) onto the equivariant maps.
    fn project<'py>(&self, py: Python<'py>, w: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let m = matrix_arg(w, "w", (self.inner.dim_out(), self.inner.dim_in()))?;
        matrix_to_numpy(py, &self.inner.project(&m).map_err(Error::from)?)
    }

    /// The map of parameters ``theta`` (``[dim]``).
    fn matrix<'py>(&self, py: Python<'py>, theta: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let (shape, values) = floats(theta, "theta", &[1], "parameters of shape [dim]")?;
        if shape[0] != self.inner.num_params() {
            return Err(Error::arg(
                "theta",
                format!("{} parameters, the maps have {}", shape[0], self.inner.num_params()),
            )
            .into());
        }
        let m = values.with_slice(|v| self.inner.matrix(v)).map_err(Error::from)?;
        matrix_to_numpy(py, &m)
    }

    fn __repr__(&self) -> String {
        format!("EquivariantMaps({} -> {}, dim {})", self.inner.dim_in(), self.inner.dim_out(), self.inner.num_params())
    }
}

/// A float matrix argument of a given shape.
fn matrix_arg(obj: &Bound<'_, PyAny>, name: &str, (r, c): (usize, usize)) -> Result<DMatrix<f64>, Error> {
    let (shape, values) = floats(obj, name, &[2], &format!("a matrix of shape [{r}, {c}]"))?;
    if shape != [r, c] {
        return Err(Error::new(
            Kind::Config,
            format!("{name}: expected a matrix of shape ({r}, {c}), got {}", crate::arrays::shape_text(&shape)),
        ));
    }
    Ok(values.with_slice(|v| DMatrix::from_row_slice(r, c, v)))
}

/// The basis of the equivariant linear maps from ``rep_in`` to ``rep_out``: ``[dim, d_out,
/// d_in]``.
#[pyfunction]
pub fn equivariant_basis<'py>(
    py: Python<'py>,
    rep_in: &Representation,
    rep_out: &Representation,
) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    EquivariantMaps::new(py, rep_in, rep_out)?.basis(py)
}

/// The orthogonal projection of ``w`` (``[d_out, d_in]``) onto the equivariant linear maps from
/// ``rep_in`` to ``rep_out``.
#[pyfunction]
pub fn project_equivariant<'py>(
    py: Python<'py>,
    w: &Bound<'py, PyAny>,
    rep_in: &Representation,
    rep_out: &Representation,
) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    EquivariantMaps::new(py, rep_in, rep_out)?.project(py, w)
}
