//! The `bronchosim` command line.

fn main() {
    println!("bronchosim {}", env!("CARGO_PKG_VERSION"));
}
