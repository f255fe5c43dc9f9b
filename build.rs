//! Generates the C header with cbindgen into `target/<profile>/tfms3.h`, from src/ffi alone:
//! every `tfms3_*` type lives there, so nothing internal can leak into the header.
//! `make header` copies it to `include/tfms3.h` (committed); `make check-header` fails
//! when the committed header is stale.

use std::path::PathBuf;

fn main() {
    // Feature `tch`: libtorch's folder as an rpath (see crates/tabpfn/build.rs).
    if let Some(lib) = std::env::var_os("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib.to_string_lossy());
        if std::env::var_os("TCH_LINK_CUDA").is_some() {
            println!("cargo:rustc-link-arg=-Wl,--no-as-needed,-ltorch,--as-needed");
        }
    }
    println!("cargo:rerun-if-env-changed=TCH_LINK_CUDA");
    println!("cargo:rustc-cdylib-link-arg=-Wl,-soname,libtfms3.so.0");
    println!("cargo:rerun-if-changed=src/ffi");
    println!("cargo:rerun-if-changed=cbindgen.toml");
    let crate_dir = std::env::var("CARGO_MANIFEST_DIR").unwrap();
    let out_dir = PathBuf::from(std::env::var("OUT_DIR").unwrap());
    // OUT_DIR = target/<profile>/build/tfms3-<hash>/out
    let profile_dir = out_dir.ancestors().nth(3).map(PathBuf::from).unwrap_or(out_dir.clone());
    let config = cbindgen::Config::from_file(PathBuf::from(&crate_dir).join("cbindgen.toml"))
        .expect("cbindgen.toml");
    match cbindgen::Builder::new().with_src(PathBuf::from(&crate_dir).join("src/ffi/mod.rs")).with_config(config).generate() {
        Ok(b) => {
            b.write_to_file(profile_dir.join("tfms3.h"));
        }
        Err(e) => println!("cargo:warning=cbindgen failed: {e}"),
    }
}
