//! Prints the worst-case bus-load table of the default topology (docs/CONVENTIONS.md) and checks
//! it against the 70 % budget: `cargo run -p can_protocol --example busload_table`.

fn main() -> Result<(), can_protocol::Error> {
    let t = can_protocol::busload::Topology::default_robot()?;
    print!("{}", t.table()?);
    t.check(can_protocol::busload::DEFAULT_BUDGET)?;
    println!("all buses within the 70 % budget");
    Ok(())
}
