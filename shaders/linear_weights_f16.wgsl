// linear.wgsl's weight element type for weights stored in half precision (the module starts
// with `enable f16;`, which the engine puts before the prelude). Half the bytes of an f32 weight
// to read from memory and to stage in workgroup memory; the kernel widens each to f32 before it
// multiplies.
alias Weight = f16;
