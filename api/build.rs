//! Compiles the `.proto` files with protox (pure Rust: no system `protoc`) and generates the
//! prost messages and tonic client/server code, plus the encoded descriptor set that the
//! server's gRPC reflection serves.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=proto");
    let fds = protox::compile(["gazegate/v1/gazegate.proto"], ["proto"])?;
    let out = std::path::PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(
        out.join("gazegate_descriptor.bin"),
        prost::Message::encode_to_vec(&fds),
    )?;
    tonic_prost_build::configure().compile_fds(fds)?;
    // The Open Inference Protocol, for the remote detector: a client only.
    let oip = protox::compile(["inference/open_inference.proto"], ["proto"])?;
    tonic_prost_build::configure()
        .build_server(false)
        .compile_fds(oip)?;
    Ok(())
}
