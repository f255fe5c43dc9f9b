//! Link arguments only: the cdylib's SONAME and (feature `tch`) libtorch's rpath. The C
//! header is not generated here, so that building tfms3 never runs cbindgen: `make header`
//! generates it with crates/header (`cargo run -p tfms3-header`) and `make check-header`
//! checks the committed `include/tfms3.h` against it.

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
    // Only the environment matters (no rerun-if-changed on files: none is read here).
    println!("cargo:rerun-if-changed=build.rs");
}
