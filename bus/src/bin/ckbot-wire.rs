//! The wire of one CAN segment as a standalone process: `ckbot-wire <spec-json | @file>`.
//! The launcher normally starts it as `ckbot wire ...`; both run [`bus::process::run_wire`].

fn main() -> anyhow::Result<()> {
    bus::process::die_with_parent();
    let arg = std::env::args()
        .nth(1)
        .ok_or_else(|| anyhow::anyhow!("usage: ckbot-wire <spec-json | @file>"))?;
    let spec: bus::process::WireSpec = bus::process::read_spec(&arg)?;
    bus::process::init_logging(&spec.ctx, "wire")?;
    bus::process::run_wire(spec)
}
