//! The column machinery shared by every table: column definitions with their unit and
//! description (Arrow field metadata), record batches, and Arrow arrays from vectors.

use crate::error::{AnalysisError, Result};
use arrow::array::{ArrayRef, BooleanArray, Float64Array, Int64Array, StringArray, UInt32Array};
use arrow::datatypes::{DataType, Field, Schema};
use arrow::record_batch::RecordBatch;
use std::collections::HashMap;
use std::sync::Arc;

use DataType::Int64;

/// A column definition: name, type, unit (None for non-quantities) and description.
pub(super) struct Col {
    pub(super) name: &'static str,
    dt: DataType,
    nullable: bool,
    pub(super) doc: Doc,
}

/// Where a column's unit and description come from.
pub(super) enum Doc {
    /// A field of a protobuf message (`Tick`, ...) of the same name as the column: its
    /// `.proto` comment ([`schema::field_doc()`]), the one place they are written.
    Proto(&'static str),
    /// A column that is no protobuf field (derived, or run-level): written here.
    Own {
        /// Unit (None for non-quantities).
        unit: Option<&'static str>,
        /// One-line description.
        desc: &'static str,
    },
}

/// A column with its own unit and description.
pub(super) const fn col(
    name: &'static str,
    dt: DataType,
    unit: Option<&'static str>,
    desc: &'static str,
) -> Col {
    Col {
        name,
        dt,
        nullable: false,
        doc: Doc::Own { unit, desc },
    }
}

/// A nullable column with its own unit and description.
pub(super) const fn ncol(
    name: &'static str,
    dt: DataType,
    unit: Option<&'static str>,
    desc: &'static str,
) -> Col {
    Col {
        name,
        dt,
        nullable: true,
        doc: Doc::Own { unit, desc },
    }
}

/// The column of field `name` of protobuf message `message`: unit and description from
/// the `.proto` comment.
pub(super) const fn proto(message: &'static str, name: &'static str, dt: DataType) -> Col {
    Col {
        name,
        dt,
        nullable: false,
        doc: Doc::Proto(message),
    }
}

impl Col {
    /// The column's unit (None for non-quantities) and description. A proto column whose
    /// field does not exist has neither (a test of the tables refuses that).
    pub(super) fn unit_and_description(&self) -> (Option<&'static str>, &'static str) {
        match self.doc {
            Doc::Own { unit, desc } => (unit, desc),
            Doc::Proto(message) => schema::field_doc(message, self.name)
                .map_or((None, ""), |d| (d.unit(), d.description)),
        }
    }
}

/// The Arrow field of a column, with `unit` (when it has one) and `description` metadata.
pub(super) fn field(c: &Col) -> Field {
    let (unit, desc) = c.unit_and_description();
    let mut md = HashMap::new();
    if let Some(u) = unit {
        md.insert("unit".to_string(), u.to_string());
    }
    md.insert("description".to_string(), desc.to_string());
    Field::new(c.name, c.dt.clone(), c.nullable).with_metadata(md)
}

pub(super) fn batch(table: &str, cols: &[Col], arrays: Vec<ArrayRef>) -> Result<RecordBatch> {
    let schema = Schema::new(cols.iter().map(field).collect::<Vec<_>>());
    RecordBatch::try_new(Arc::new(schema), arrays).map_err(|source| AnalysisError::Arrow {
        table: table.to_string(),
        source,
    })
}

pub(super) fn f64s(v: Vec<f64>) -> ArrayRef {
    Arc::new(Float64Array::from(v))
}
pub(super) fn i64s(v: Vec<i64>) -> ArrayRef {
    Arc::new(Int64Array::from(v))
}
pub(super) fn u32s(v: Vec<u32>) -> ArrayRef {
    Arc::new(UInt32Array::from(v))
}
pub(super) fn bools(v: Vec<bool>) -> ArrayRef {
    Arc::new(BooleanArray::from(v))
}
pub(super) fn strs<S: AsRef<str>>(v: &[S]) -> ArrayRef {
    Arc::new(StringArray::from_iter_values(v.iter().map(AsRef::as_ref)))
}
pub(super) fn opt_f64s(v: Vec<Option<f64>>) -> ArrayRef {
    Arc::new(Float64Array::from(v))
}
pub(super) fn opt_i64s(v: Vec<Option<i64>>) -> ArrayRef {
    Arc::new(Int64Array::from(v))
}
pub(super) fn opt_strs(v: Vec<Option<String>>) -> ArrayRef {
    Arc::new(StringArray::from(v))
}

/// Nanoseconds as `i64` (saturating: log times are far below 2^63).
pub(super) fn ns(x: u64) -> i64 {
    i64::try_from(x).unwrap_or(i64::MAX)
}

pub(super) const LOG_TIME: Col = col(
    "log_time_ns",
    Int64,
    Some("ns"),
    "MCAP log time of the message (ns since the Unix epoch on the machine, since the start in simulations)",
);

/// A vector as an Arrow array.
pub(super) trait IntoColumn {
    fn into_column(self) -> ArrayRef;
}
impl IntoColumn for Vec<f64> {
    fn into_column(self) -> ArrayRef {
        f64s(self)
    }
}
impl IntoColumn for Vec<i64> {
    fn into_column(self) -> ArrayRef {
        i64s(self)
    }
}
impl IntoColumn for Vec<u32> {
    fn into_column(self) -> ArrayRef {
        u32s(self)
    }
}
impl IntoColumn for Vec<bool> {
    fn into_column(self) -> ArrayRef {
        bools(self)
    }
}
pub(super) fn column_of<T: IntoColumn>(v: T) -> ArrayRef {
    v.into_column()
}
