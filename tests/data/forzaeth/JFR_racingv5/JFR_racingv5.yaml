free_thresh: 0.196
image: JFR_racingv5.png
negate: 0
occupied_thresh: 0.65
origin:
- -7.748979949951172
- -6.321185302734375
- 0
resolution: 0.05000000074505806
