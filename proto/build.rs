//! Compiles `annotation/v1/annotation.proto` and `expert/v1/expert.proto` with a vendored `protoc`, so a
//! fresh machine needs no system install.
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let protoc = protoc_bin_vendored::protoc_bin_path()?;
    // SAFETY-free: build scripts are single-threaded, and prost-build reads PROTOC from the environment.
    unsafe_env_set("PROTOC", protoc);
    println!("cargo:rerun-if-changed=annotation/v1/annotation.proto");
    println!("cargo:rerun-if-changed=expert/v1/expert.proto");
    let out = std::path::PathBuf::from(std::env::var("OUT_DIR")?);
    let descriptors = out.join("annotation_descriptor.bin");
    tonic_prost_build::configure()
        // For server reflection: clients list and call the services without the proto file.
        .file_descriptor_set_path(descriptors)
        .build_server(true)
        .build_client(true)
        .compile_protos(&["annotation/v1/annotation.proto"], &["."])?;
    // The worker protocol on its own (the annotation server does not serve it, so reflection does
    // not list it); its annotation.v1 types are the ones generated above. Its own folder: the
    // generator also writes a file for the imported package, which must not replace the one above.
    let expert = out.join("expert");
    std::fs::create_dir_all(&expert)?;
    tonic_prost_build::configure()
        .out_dir(&expert)
        .build_server(true)
        .build_client(true)
        .extern_path(".annotation.v1", "crate::annotation::v1")
        .compile_protos(&["expert/v1/expert.proto"], &["."])?;
    Ok(())
}

#[allow(unsafe_code)]
fn unsafe_env_set(key: &str, value: std::path::PathBuf) {
    // Edition 2024 marks set_var unsafe because other threads may read the environment; a build
    // script runs on one thread before prost-build starts.
    unsafe { std::env::set_var(key, value) };
}
