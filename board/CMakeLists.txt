# board: one folder per board. sim is the simulated board (virtual studio).
add_subdirectory(sim)
# The emulated board (qemu + vcan + vivid): a small tool for inside its VM.
add_subdirectory(qemu)
