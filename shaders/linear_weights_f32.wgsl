// linear.wgsl's weight element type on every device: f32.
alias Weight = f32;
