//! numpy arrays in and out: joint vectors checked for shape and finiteness (`ValueError` naming
//! the argument), matrices and stacks of poses out.

use nalgebra::{DMatrix, Matrix4};
use numpy::{
    AllowTypeChange, PyArray2, PyArray3, PyArrayLikeDyn, PyArrayMethods, PyUntypedArrayMethods,
};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

/// `value` as a vector of `n` finite floats (anything `numpy.asarray(value, float)` accepts);
/// `ValueError` naming `what` for another shape or a NaN / infinite entry.
pub fn joint_vector(value: &Bound<'_, PyAny>, what: &str, n: usize) -> PyResult<Vec<f64>> {
    let arr: PyArrayLikeDyn<'_, f64, AllowTypeChange> = value.extract().map_err(|e| {
        PyValueError::new_err(format!(
            "{what}: expected an array of {n} floats (one per joint): {e}"
        ))
    })?;
    let shape = arr.shape();
    if shape != [n] {
        return Err(PyValueError::new_err(format!(
            "{what}: expected shape ({n},) (one value per joint), got {}",
            shape_text(shape)
        )));
    }
    let v: Vec<f64> = arr.as_array().iter().copied().collect();
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(PyValueError::new_err(format!(
            "{what}[{i}] is not finite ({})",
            v[i]
        )));
    }
    Ok(v)
}

/// `(a, b)` like numpy prints a shape.
fn shape_text(shape: &[usize]) -> String {
    match shape {
        [one] => format!("({one},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(usize::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// `m` as a 2-D array of the same shape.
pub fn matrix<'py>(py: Python<'py>, m: &DMatrix<f64>) -> Bound<'py, PyArray2<f64>> {
    let out = PyArray2::<f64>::zeros(py, [m.nrows(), m.ncols()], false);
    {
        let mut rw = out.readwrite();
        let mut view = rw.as_array_mut();
        for ((r, c), x) in view.indexed_iter_mut() {
            *x = m[(r, c)];
        }
    }
    out
}

/// `frames` as an array of shape (len, 4, 4).
pub fn poses<'py>(py: Python<'py>, frames: &[Matrix4<f64>]) -> PyResult<Bound<'py, PyArray3<f64>>> {
    let out = PyArray3::<f64>::zeros(py, [frames.len(), 4, 4], false);
    {
        let mut rw = out.readwrite();
        let mut view = rw.as_array_mut();
        for ((k, r, c), x) in view.indexed_iter_mut() {
            *x = frames[k][(r, c)];
        }
    }
    Ok(out)
}
