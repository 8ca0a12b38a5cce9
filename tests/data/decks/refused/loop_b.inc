* second half of a loop
.include loop_a.inc
