//! With the `tch` feature: embed libtorch's library folder as an rpath, so the crate's tests,
//! benches and binaries run without LD_LIBRARY_PATH. `DEP_TCH_LIBTORCH_LIB` comes from torch-sys
//! (`links = "tch"`), which is why torch-sys is a direct dependency. Without the feature this
//! does nothing.
fn main() {
    println!("cargo:rerun-if-env-changed=TCH_LINK_CUDA");
    if let Some(lib) = std::env::var_os("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib.to_string_lossy());
        // CUDA: `--as-needed` drops libtorch.so (-> libtorch_cuda.so) because no symbol of it is
        // referenced, and then Cuda::is_available() is false even on a GPU machine.
        if std::env::var_os("TCH_LINK_CUDA").is_some() {
            println!("cargo:rustc-link-arg=-Wl,--no-as-needed,-ltorch,--as-needed");
        }
    }
}
