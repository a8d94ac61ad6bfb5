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

    prost_build::Config::new().compile_fds(fds)?;
    Ok(())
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
