//! Compiles `proto/excavlog/v1/*.proto` without any system `protoc`.
//!
//! `protox` parses the files into a `FileDescriptorSet` (with comments, so the field units
//! travel with every log), `prost-build` generates the Rust types from it, and one
//! self-contained descriptor set per `.proto` file is written to `OUT_DIR/fds/` so each
//! MCAP schema record carries only the file that defines its message (plus its imports).

use std::{collections::BTreeSet, env, fs, path::PathBuf};

use prost::Message as _;
use prost_types::{FileDescriptorProto, FileDescriptorSet};

type BoxError = Box<dyn std::error::Error>;

fn main() -> Result<(), BoxError> {
    let proto_root = PathBuf::from("proto");
    let package_dir = proto_root.join("excavlog").join("v1");
    println!("cargo:rerun-if-changed={}", proto_root.display());

    let mut files = Vec::new();
    for entry in fs::read_dir(&package_dir)? {
        let path = entry?.path();
        if path.extension().is_some_and(|e| e == "proto") {
            println!("cargo:rerun-if-changed={}", path.display());
            files.push(path);
        }
    }
    files.sort();

    let fds = protox::compile(&files, [&proto_root])?;
    let out_dir = PathBuf::from(env::var("OUT_DIR")?);

    // The whole package, for `schema::DESCRIPTOR_SET`.
    fs::write(out_dir.join("excavlog.v1.fds.bin"), fds.encode_to_vec())?;

    // One set per file: the file itself and everything it imports, dependencies first.
    let fds_dir = out_dir.join("fds");
    fs::create_dir_all(&fds_dir)?;
    for file in &fds.file {
        let name = file.name();
        let mut set = FileDescriptorSet::default();
        let mut seen = BTreeSet::new();
        add_with_deps(&fds.file, name, &mut seen, &mut set.file)?;
        let stem = name
            .rsplit('/')
            .next()
            .and_then(|n| n.strip_suffix(".proto"))
            .ok_or_else(|| format!("unexpected proto file name {name}"))?;
        fs::write(fds_dir.join(format!("{stem}.bin")), set.encode_to_vec())?;
    }

    // Each field's unit and description, from its comment (see `schema::field_doc`).
    fs::write(out_dir.join("field_docs.rs"), field_docs(&fds.file)?)?;

    prost_build::Config::new().compile_fds(fds)?;
    Ok(())
}

/// The tag that gives a field's unit in its comment: `[unit: rad/s]`.
const UNIT_TAG: &str = "[unit:";

/// Rust source of `FIELD_DOCS`: one `FieldDoc` per field of every message (top-level
/// messages only: the package has no nested ones), from the field's leading comment. The
/// description is the comment without its unit tag, its lines joined; a comment without
/// a tag gives `unit_tag: None` (a test of the crate refuses it), one with two tags is an
/// error here.
fn field_docs(files: &[FileDescriptorProto]) -> Result<String, BoxError> {
    let mut out = String::from("/// Every field of the package, in `.proto` order.\n");
    out.push_str("pub const FIELD_DOCS: &[FieldDoc] = &[\n");
    for file in files {
        let locations = file
            .source_code_info
            .as_ref()
            .map(|s| s.location.as_slice())
            .unwrap_or_default();
        for (mi, message) in file.message_type.iter().enumerate() {
            for (fi, field) in message.field.iter().enumerate() {
                // Path of a field: message_type (4), index, field (2), index.
                let path = [4, mi as i32, 2, fi as i32];
                let comment = locations
                    .iter()
                    .find(|l| l.path == path)
                    .map(|l| l.leading_comments())
                    .unwrap_or_default();
                let (unit, description) = split_unit_tag(comment).map_err(|e| {
                    format!("{}: {}.{}: {e}", file.name(), message.name(), field.name())
                })?;
                out.push_str(&format!(
                    "    FieldDoc {{ message: {:?}, field: {:?}, unit_tag: {:?}, description: {:?} }},\n",
                    message.name(),
                    field.name(),
                    unit,
                    description
                ));
            }
        }
    }
    out.push_str("];\n");
    Ok(out)
}

/// Splits a comment into its `[unit: U]` tag (`None` without one) and the rest, with the
/// lines joined by single spaces.
fn split_unit_tag(comment: &str) -> Result<(Option<String>, String), BoxError> {
    let mut unit = None;
    let mut rest = comment.to_string();
    if let Some(start) = rest.find(UNIT_TAG) {
        let len = rest[start..]
            .find(']')
            .ok_or_else(|| format!("unclosed `{UNIT_TAG}` tag"))?;
        let u = rest[start + UNIT_TAG.len()..start + len].trim().to_string();
        if u.is_empty() {
            return Err("empty unit tag".into());
        }
        unit = Some(u);
        rest.replace_range(start..=start + len, "");
        if rest.contains(UNIT_TAG) {
            return Err("more than one unit tag".into());
        }
    }
    let description = rest.split_whitespace().collect::<Vec<_>>().join(" ");
    Ok((unit, description))
}

/// Appends `name` and, before it, its transitive imports, each once.
fn add_with_deps(
    all: &[FileDescriptorProto],
    name: &str,
    seen: &mut BTreeSet<String>,
    out: &mut Vec<FileDescriptorProto>,
) -> Result<(), BoxError> {
    if !seen.insert(name.to_owned()) {
        return Ok(());
    }
    let file = all
        .iter()
        .find(|f| f.name() == name)
        .ok_or_else(|| format!("import {name} not in the compiled set"))?;
    for dep in &file.dependency {
        add_with_deps(all, dep, seen, out)?;
    }
    out.push(file.clone());
    Ok(())
}
