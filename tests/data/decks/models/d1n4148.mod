* small-signal diode, vendor-style parameters (continuation lines)
.model D1N4148 D(IS=2.52n RS=0.568 N=1.752
+ CJO=4p M=0.4 TT=20n
+ BV=100 IBV=100u)
