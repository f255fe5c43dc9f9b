// The same rpath embedding as crates/tabpfn/build.rs (a link argument of a dependency's build
// script does not reach this package's binaries, so pfn-train needs its own); one copy of the
// logic, included here. DEP_TCH_LIBTORCH_LIB comes from torch-sys, a direct dependency for that
// reason. (This crate is not published, so the path outside it is fine.)
include!("../tabpfn/build.rs");
