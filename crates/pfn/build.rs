//! With the `tch` feature: embed libtorch's library folder as an rpath (as crates/tabpfn/build.rs
//! does: a link argument of a dependency's build script does not reach this package's
//! binaries), so `pfn-train` runs without LD_LIBRARY_PATH. `DEP_TCH_LIBTORCH_LIB` comes from
//! torch-sys, a direct dependency for that reason.
fn main() {
    println!("cargo:rerun-if-env-changed=TCH_LINK_CUDA");
    if let Some(lib) = std::env::var_os("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib.to_string_lossy());
        if std::env::var_os("TCH_LINK_CUDA").is_some() {
            println!("cargo:rustc-link-arg=-Wl,--no-as-needed,-ltorch,--as-needed");
        }
    }
}
