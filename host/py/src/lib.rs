//! The Python API of modrob: the extension module `modrob` (PyO3), built into a wheel with
//! maturin (`maturin build --release -m host/py/Cargo.toml`, README "Python API and Foxglove").
//!
//! What it exposes is the host's model layer, unchanged: [`CharacterizationFile`] (a
//! characterization file, or the bundled LWA-4P file), and [`Model`] (synthesis from an assembly
//! of a file or from encoded records, URDF, RNEA, gravity, mass matrix, forward kinematics on
//! numpy arrays). Units are the library's: rad and m for joint positions (per joint type), N·m
//! and N for torques and forces, kg·m² and kg for the mass matrix, world frame W for poses.
//!
//! Errors are the library's, as Python exceptions carrying the library's message: a file that
//! cannot be used raises [`CharacterizationError`], a record that does not decode or validate
//! [`RecordError`], an assembly that cannot be synthesized [`SynthesisError`] (all three derive
//! from [`ModrobError`]); an array of the wrong shape or with a non-finite entry raises
//! `ValueError` naming the argument, the shape expected and the entry.

mod arrays;
mod errors;

use std::path::PathBuf;

use numpy::{PyArray1, PyArray2, PyArray3};
use pyo3::prelude::*;

use modrob_model::urdf::{UrdfOptions, to_urdf_with};
use modrob_model::{self as m, SynthesisOptions, Workspace};
use modrob_records::characterization::CharacterizationFile as File;
use protocol::record::{self, ModuleRecord};

use arrays::{joint_vector, matrix, poses};
use errors::{CharacterizationError, ModrobError, RecordError, SynthesisError};

/// The name that stands for the bundled LWA-4P file (the default wherever a path is optional).
const BUNDLED: &str = modrob_records::BUNDLED_LWA4P_NAME;

/// A characterization file (TOML) whose every module record passed validation.
///
/// `CharacterizationFile()` is the bundled LWA-4P file (the paper's Schunk arm, assemblies I,
/// II, III); `CharacterizationFile(path)` reads a file (at most 4 MiB).
#[pyclass(module = "modrob", frozen)]
struct CharacterizationFile {
    file: File,
}

#[pymethods]
impl CharacterizationFile {
    #[new]
    #[pyo3(signature = (path=None))]
    fn new(path: Option<PathBuf>) -> PyResult<Self> {
        let path = path.unwrap_or_else(modrob_records::default_modules);
        let file = File::load(&path).map_err(errors::characterization)?;
        Ok(CharacterizationFile { file })
    }

    /// Parse characterization-file text; `origin` names it in error messages.
    #[staticmethod]
    #[pyo3(signature = (text, origin="<string>"))]
    fn parse(text: &str, origin: &str) -> PyResult<Self> {
        let file = File::parse(text, origin).map_err(errors::characterization)?;
        Ok(CharacterizationFile { file })
    }

    /// Where the file came from (its path, or `<bundled schunk-lwa4p.toml>`).
    #[getter]
    fn origin(&self) -> String {
        self.file.origin().to_string()
    }

    /// Names of the assemblies, in file order.
    #[getter]
    fn assemblies(&self) -> Vec<String> {
        self.file.assembly_names().map(str::to_string).collect()
    }

    /// Names of the modules, in file order.
    #[getter]
    fn modules(&self) -> Vec<String> {
        self.file.modules().iter().map(|e| e.name.clone()).collect()
    }

    /// The records of an assembly, base first, each encoded exactly as its module stores and
    /// serves it (`[version][postcard][CRC-32]`, the bytes of `modrob record encode`).
    fn records(&self, assembly: &str) -> PyResult<Vec<Vec<u8>>> {
        let records = self
            .file
            .assembly(assembly)
            .map_err(errors::characterization)?;
        records.iter().map(encoded).collect()
    }

    /// Synthesize the model of an assembly of this file, within the file's plausible ranges.
    #[pyo3(signature = (assembly, *, allow_inconsistent=false))]
    fn model(&self, assembly: &str, allow_inconsistent: bool) -> PyResult<Model> {
        model_of(&self.file, assembly, allow_inconsistent)
    }

    fn __repr__(&self) -> String {
        format!(
            "CharacterizationFile({:?}: {} modules, assemblies {})",
            self.file.origin(),
            self.file.modules().len(),
            self.assemblies().join(", ")
        )
    }
}

/// The synthesized model of one assembly: kinematics (extended D-H), link dynamics, rotors.
///
/// Build it with `Model.from_file(path=None, assembly="I")` or `Model.from_records([...])`.
/// Joint vectors are 1-D arrays of `dof` floats (anything `numpy.asarray` accepts).
#[pyclass(module = "modrob", frozen)]
struct Model {
    model: m::Model,
    assembly: Option<String>,
}

#[pymethods]
impl Model {
    /// Synthesize assembly `assembly` of the characterization file at `path` (default: the
    /// bundled LWA-4P file).
    #[staticmethod]
    #[pyo3(signature = (path=None, assembly="I", *, allow_inconsistent=false))]
    fn from_file(
        path: Option<PathBuf>,
        assembly: &str,
        allow_inconsistent: bool,
    ) -> PyResult<Self> {
        let path = path.unwrap_or_else(modrob_records::default_modules);
        let file = File::load(&path).map_err(errors::characterization)?;
        model_of(&file, assembly, allow_inconsistent)
    }

    /// Synthesize the assembly whose encoded records (base first, each `bytes` as a module
    /// serves it) are `records`; each is decoded and validated within the firmware's hard
    /// bounds first.
    #[staticmethod]
    #[pyo3(signature = (records, *, allow_inconsistent=false))]
    fn from_records(records: Vec<Vec<u8>>, allow_inconsistent: bool) -> PyResult<Self> {
        let decoded = records
            .iter()
            .enumerate()
            .map(|(i, bytes)| {
                record::decode(bytes)
                    .map_err(|e| RecordError::new_err(format!("records[{i}]: {e}")))
            })
            .collect::<PyResult<Vec<ModuleRecord>>>()?;
        let opts = SynthesisOptions {
            warn_on_inconsistency: allow_inconsistent,
            ..SynthesisOptions::default()
        };
        let model = m::Model::from_records(&decoded, &opts).map_err(errors::synthesis)?;
        Ok(Model {
            model,
            assembly: None,
        })
    }

    /// Number of joints.
    #[getter]
    fn dof(&self) -> usize {
        self.model.dof()
    }

    /// The assembly's name when built from a file, else `None`.
    #[getter]
    fn assembly(&self) -> Option<String> {
        self.assembly.clone()
    }

    /// The joint modules' names, base first (the URDF's joint names are `joint_<name>`).
    #[getter]
    fn joint_names(&self) -> Vec<String> {
        self.model.joints().iter().map(|j| j.name.clone()).collect()
    }

    /// Warnings of the synthesis (e.g. an inconsistency allowed by `allow_inconsistent`).
    #[getter]
    fn warnings(&self) -> Vec<String> {
        self.model.warnings().to_vec()
    }

    /// URDF text of the arm, as `modrob urdf` writes it; `name` defaults to `modrob_<assembly>`
    /// (`modrob` for a model from records).
    #[pyo3(signature = (name=None))]
    fn urdf(&self, name: Option<String>) -> String {
        let name = name.unwrap_or_else(|| match &self.assembly {
            Some(a) => format!("modrob_{a}"),
            None => "modrob".to_string(),
        });
        to_urdf_with(
            &self.model,
            &UrdfOptions {
                name,
                placeholder_velocity_limit: Some(
                    modrob_records::characterization::DEFAULT_VELOCITY_LIMIT,
                ),
            },
        )
    }

    /// Inverse dynamics (RNEA, rigid body): `τ = M(q) q̈ + C(q, q̇) q̇ + g(q)`, N·m (N for
    /// prismatic joints); no rotor inertia, no friction.
    fn rnea<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        qd: &Bound<'py, PyAny>,
        qdd: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let n = self.model.dof();
        let (q, qd, qdd) = (
            joint_vector(q, "q", n)?,
            joint_vector(qd, "qd", n)?,
            joint_vector(qdd, "qdd", n)?,
        );
        let mut ws = Workspace::new(&self.model);
        let mut tau = vec![0.0; n];
        m::rnea(&self.model, &mut ws, &q, &qd, &qdd, &mut tau);
        Ok(PyArray1::from_vec(py, tau))
    }

    /// Gravity torques `g(q)`, N·m (N for prismatic joints).
    fn gravity<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let n = self.model.dof();
        let q = joint_vector(q, "q", n)?;
        let mut ws = Workspace::new(&self.model);
        let mut g = vec![0.0; n];
        m::gravity(&self.model, &mut ws, &q, &mut g);
        Ok(PyArray1::from_vec(py, g))
    }

    /// Joint-space inertia matrix `M(q)` (dof × dof), rigid body plus the reflected rotor
    /// inertia `k_r² I_m` on the diagonal; kg·m² (kg for prismatic rows).
    fn mass_matrix<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let n = self.model.dof();
        let q = joint_vector(q, "q", n)?;
        let mut ws = Workspace::new(&self.model);
        let mut mm = nalgebra::DMatrix::zeros(n, n);
        m::mass_matrix(&self.model, &mut ws, &q, &mut mm);
        Ok(matrix(py, &mm))
    }

    /// World poses (4 × 4 homogeneous, m) of the D-H frames 0 (base) … dof at `q`: an array of
    /// shape (dof + 1, 4, 4).
    fn forward_kinematics<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray3<f64>>> {
        let n = self.model.dof();
        let q = joint_vector(q, "q", n)?;
        let mut ws = Workspace::new(&self.model);
        m::forward_kinematics(&self.model, &mut ws, &q);
        let frames: Vec<_> = (0..=n).map(|i| ws.frame(i)).collect();
        poses(py, &frames)
    }

    /// World pose (4 × 4 homogeneous, m) of the tool frame (the URDF's `tool` frame) at `q`.
    fn tool_pose<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let n = self.model.dof();
        let q = joint_vector(q, "q", n)?;
        let mut ws = Workspace::new(&self.model);
        let pose = m::tool_pose(&self.model, &mut ws, &q);
        Ok(matrix(
            py,
            &nalgebra::DMatrix::from_iterator(4, 4, pose.iter().copied()),
        ))
    }

    fn __repr__(&self) -> String {
        format!(
            "Model(assembly={}, dof={}, joints=[{}])",
            match &self.assembly {
                Some(a) => format!("{a:?}"),
                None => "None".to_string(),
            },
            self.model.dof(),
            self.joint_names().join(", ")
        )
    }
}

/// The record as a module stores it.
fn encoded(rec: &ModuleRecord) -> PyResult<Vec<u8>> {
    let mut buf = [0u8; record::MAX_ENCODED_LEN];
    let len = record::encode(rec, &mut buf).map_err(|e| {
        RecordError::new_err(format!(
            "module {} (serial {}): {e}",
            record::printable(&rec.name),
            rec.identity.serial
        ))
    })?;
    Ok(buf[..len].to_vec())
}

fn model_of(file: &File, assembly: &str, allow_inconsistent: bool) -> PyResult<Model> {
    let records = file.assembly(assembly).map_err(errors::characterization)?;
    let opts = SynthesisOptions {
        warn_on_inconsistency: allow_inconsistent,
        plausibility: file.plausibility(),
    };
    let model = m::Model::from_records(&records, &opts)
        .map_err(|e| errors::synthesis_in(e, &format!("{}: assembly {assembly}", file.origin())))?;
    Ok(Model {
        model,
        assembly: Some(assembly.to_string()),
    })
}

/// The module `modrob`.
#[pymodule]
#[pyo3(name = "modrob")]
fn modrob_module(module: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = module.py();
    module.add_class::<CharacterizationFile>()?;
    module.add_class::<Model>()?;
    module.add("ModrobError", py.get_type::<ModrobError>())?;
    module.add(
        "CharacterizationError",
        py.get_type::<CharacterizationError>(),
    )?;
    module.add("RecordError", py.get_type::<RecordError>())?;
    module.add("SynthesisError", py.get_type::<SynthesisError>())?;
    module.add("BUNDLED_LWA4P", BUNDLED)?;
    module.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
