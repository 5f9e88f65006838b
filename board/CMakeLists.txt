# board: one folder per board. sim is the simulated board (virtual studio).
add_subdirectory(sim)
