* first half of a loop
.include loop_b.inc
