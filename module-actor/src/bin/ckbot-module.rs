//! One CKBot module as a standalone process: `ckbot-module <spec-json | @file>`.
//! The launcher normally starts it as `ckbot module ...`; both run [`module_actor::process::run`].

fn main() -> anyhow::Result<()> {
    bus::process::die_with_parent();
    let arg = std::env::args()
        .nth(1)
        .ok_or_else(|| anyhow::anyhow!("usage: ckbot-module <spec-json | @file>"))?;
    let spec: module_actor::process::ModuleSpec = bus::process::read_spec(&arg)?;
    bus::process::init_logging(&spec.ctx, "module")?;
    module_actor::process::run(spec)
}
