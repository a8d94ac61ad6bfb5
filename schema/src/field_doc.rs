//! Each protobuf field's unit and description, taken at build time from its comment in
//! `schema/proto/excavlog/v1/*.proto`: the `.proto` files are the one place they are
//! written, and every table or plot that shows a field takes them from here.
//!
//! # Convention
//!
//! Every field's leading comment says what the field is and ends with a unit tag
//! `[unit: U]`:
//!
//! - `U` is the unit of the value as the log stores it: SI (`rad`, `rad/s`, `N m`, `s`,
//!   `ns`), `bytes` for a size, `1` for a dimensionless quantity or a count;
//! - `U` is `-` ([`NO_UNIT`]) for a value that is not a quantity: a flag, a text, a set of
//!   bits, an identifier, a payload.
//!
//! The description is the comment without the tag, its lines joined. A field without a
//! tag fails a test of this crate.

/// The unit tag of a field that is not a quantity (`[unit: -]`).
pub const NO_UNIT: &str = "-";

/// Documentation of one protobuf field, from its `.proto` comment.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FieldDoc {
    /// The message's name, without the package (`Tick`).
    pub message: &'static str,
    /// The field's name (`sigma`).
    pub field: &'static str,
    /// What the comment's `[unit: …]` tag says (`rad`, `1`, `-`); `None` when the comment
    /// has no tag.
    pub unit_tag: Option<&'static str>,
    /// The comment without its unit tag, on one line.
    pub description: &'static str,
}

impl FieldDoc {
    /// The field's unit; `None` for a value that is not a quantity (or an untagged field).
    pub fn unit(&self) -> Option<&'static str> {
        self.unit_tag.filter(|u| *u != NO_UNIT)
    }
}

include!(concat!(env!("OUT_DIR"), "/field_docs.rs"));

/// The documentation of field `field` of message `message` (name without the package,
/// e.g. `field_doc("Tick", "sigma")`); `None` when there is no such field.
pub fn field_doc(message: &str, field: &str) -> Option<&'static FieldDoc> {
    FIELD_DOCS
        .iter()
        .find(|d| d.message == message && d.field == field)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.
mod tests {
    use super::*;

    #[test]
    fn lookup() {
        let d = field_doc("Tick", "sigma");
        assert_eq!(d.and_then(FieldDoc::unit), Some("rad"));
        assert!(d.is_some_and(|d| d.description.starts_with("Switching function")));
        assert_eq!(field_doc("Tick", "nope"), None);
        assert_eq!(field_doc("CanFrame", "bus").and_then(FieldDoc::unit), None);
    }

    /// Every field of every message has a documented unit: a new field without a
    /// `[unit: …]` tag fails here.
    #[test]
    fn every_field_has_a_unit_tag_and_a_description() {
        use prost::Message as _;
        let fds = prost_types::FileDescriptorSet::decode(crate::DESCRIPTOR_SET).unwrap();
        let mut n = 0;
        for file in &fds.file {
            for m in &file.message_type {
                for f in &m.field {
                    let d = field_doc(m.name(), f.name())
                        .unwrap_or_else(|| panic!("{}.{} has no FieldDoc", m.name(), f.name()));
                    let tag = d.unit_tag.unwrap_or_else(|| {
                        panic!(
                            "{}: {}.{}: the comment has no `[unit: …]` tag (`1` for a \
                             dimensionless value, `-` for one that is not a quantity)",
                            file.name(),
                            m.name(),
                            f.name()
                        )
                    });
                    assert!(
                        !tag.contains(['[', ']']),
                        "{}.{}: {tag}",
                        m.name(),
                        f.name()
                    );
                    assert!(
                        !d.description.is_empty() && !d.description.contains("[unit"),
                        "{}.{}: {:?}",
                        m.name(),
                        f.name(),
                        d.description
                    );
                    n += 1;
                }
            }
        }
        assert_eq!(n, FIELD_DOCS.len());
    }
}
