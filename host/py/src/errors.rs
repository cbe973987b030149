//! The library's errors as Python exceptions, with the library's messages.
//!
//! `ModrobError` is the base class; `CharacterizationError` (a file that cannot be read, is not
//! the schema, or has invalid content), `RecordError` (encoded record bytes that do not decode,
//! a record that breaks a validation rule) and `SynthesisError` (an assembly that cannot be
//! synthesized) derive from it.

use pyo3::PyErr;
use pyo3::create_exception;
use pyo3::exceptions::PyException;

use modrob_model::SynthesisError as Synthesis;
use modrob_records::characterization::CharacterizationError as Characterization;

create_exception!(
    modrob,
    ModrobError,
    PyException,
    "Base class of the errors of modrob."
);
create_exception!(
    modrob,
    CharacterizationError,
    ModrobError,
    "A characterization file that cannot be used (unreadable, not the schema, invalid content, unknown assembly)."
);
create_exception!(
    modrob,
    RecordError,
    ModrobError,
    "A module record that does not decode or breaks a validation rule; the message names module, serial and field."
);
create_exception!(
    modrob,
    SynthesisError,
    ModrobError,
    "An assembly that cannot be synthesized (no joint, end-effector not last, inconsistent kinematics)."
);

/// A characterization-file error: its message, every problem of an invalid file included.
pub fn characterization(e: Characterization) -> PyErr {
    CharacterizationError::new_err(e.to_string())
}

/// A synthesis error of a model from records: a record's validation error is a `RecordError`.
pub fn synthesis(e: Synthesis) -> PyErr {
    match e {
        Synthesis::Record(v) => RecordError::new_err(v.to_string()),
        other => SynthesisError::new_err(other.to_string()),
    }
}

/// [`synthesis`] with the context `where_` (file and assembly) in front of the message, as the
/// CLI prints it.
pub fn synthesis_in(e: Synthesis, where_: &str) -> PyErr {
    match e {
        Synthesis::Record(v) => RecordError::new_err(format!("{where_}: {v}")),
        other => SynthesisError::new_err(format!("{where_}: {other}")),
    }
}
