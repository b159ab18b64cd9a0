//! The `shearzone` command line.
fn main() {}
