# scanbot scan tour, map frame; stop and capture a panorama at every waypoint
frame_id: map
capture_time_s: 50.0
waypoints:
  waypoint0:
    pose:
    - 14.425
    - 2.525
    - 0.0
    orientation:
    - 0.0
    - 0.0
    - 0.980989
    - 0.194064
    kind: cover
  waypoint1:
    pose:
    - 12.725
    - 3.225
    - 0.0
    orientation:
    - 0.0
    - 0.0
    - -0.988328
    - 0.152344
    kind: cover
  waypoint2:
    pose:
    - 10.825
    - 2.625
    - 0.0
    orientation:
    - 0.0
    - 0.0
    - -0.683184
    - 0.730246
    kind: cover
  waypoint3:
    pose:
    - 10.925
    - 1.125
    - 0.0
    orientation:
    - 0.0
    - 0.0
    - 0.813966
    - 0.580913
    kind: cover
  waypoint4:
    pose:
    - 9.825
    - 4.325
    - 0.0
    orientation:
    - 0.0
    - 0.0
    - 0.838492
    - 0.544914
    kind: cover
  waypoint5:
    pose:
    - 9.025
    - 6.125
    - 0.0
    orientation:
    - 0.0
    - 0.0
    - 0.0
    - 1.0
    kind: cover
  waypoint6:
    pose:
    - 11.025
    - 6.125
    - 0.0
    orientation:
    - 0.0
    - 0.0
    - 0.0
    - 1.0
    kind: cover
  waypoint7:
    pose:
    - 13.025
    - 6.125
    - 0.0
    orientation:
    - 0.0
    - 0.0
    - -0.218153
    - 0.975915
    kind: cover
  waypoint8:
    pose:
    - 14.725
    - 5.325
    - 0.0
    orientation:
    - 0.0
    - 0.0
    - 0.936505
    - 0.350655
    kind: cover
  waypoint9:
    pose:
    - 11.625
    - 8.025
    - 0.0
    orientation:
    - 0.0
    - 0.0
    - 0.0
    - 1.0
    kind: cover
  waypoint10:
    pose:
    - 13.625
    - 8.025
    - 0.0
    orientation:
    - 0.0
    - 0.0
    - 0.996936
    - 0.078221
    kind: cover
  waypoint11:
    pose:
    - 9.825
    - 8.625
    - 0.0
    orientation:
    - 0.0
    - 0.0
    - -0.963715
    - 0.266934
    kind: cover
  waypoint12:
    pose:
    - 7.325
    - 7.125
    - 0.0
    orientation:
    - 0.0
    - 0.0
    - 0.484769
    - 0.874642
    kind: cover
  waypoint13:
    pose:
    - 8.325
    - 8.725
    - 0.0
    orientation:
    - 0.0
    - 0.0
    - -0.994029
    - 0.109117
    kind: cover
  waypoint14:
    pose:
    - 5.625
    - 8.125
    - 0.0
    orientation:
    - 0.0
    - 0.0
    - -0.636849
    - 0.770989
    kind: cover
  waypoint15:
    pose:
    - 6.125
    - 5.525
    - 0.0
    orientation:
    - 0.0
    - 0.0
    - -0.365518
    - 0.930804
    kind: cover
  waypoint16:
    pose:
    - 7.525
    - 4.225
    - 0.0
    orientation:
    - 0.0
    - 0.0
    - -0.492699
    - 0.8702
    kind: cover
  waypoint17:
    pose:
    - 8.425
    - 2.725
    - 0.0
    orientation:
    - 0.0
    - 0.0
    - -0.948683
    - 0.316228
    kind: cover
  waypoint18:
    pose:
    - 6.825
    - 1.525
    - 0.0
    orientation:
    - 0.0
    - 0.0
    - 0.883027
    - 0.469322
    kind: cover
  waypoint19:
    pose:
    - 4.125
    - 5.525
    - 0.0
    orientation:
    - 0.0
    - 0.0
    - -0.964866
    - 0.262741
    kind: cover
  waypoint20:
    pose:
    - 2.425
    - 4.525
    - 0.0
    orientation:
    - 0.0
    - 0.0
    - 0.838492
    - 0.544914
    kind: cover
  waypoint21:
    pose:
    - 1.625
    - 6.325
    - 0.0
    orientation:
    - 0.0
    - 0.0
    - 0.564603
    - 0.825362
    kind: cover
  waypoint22:
    pose:
    - 2.325
    - 8.125
    - 0.0
    orientation:
    - 0.0
    - 0.0
    - -0.680979
    - 0.732303
    kind: cover
  waypoint23:
    pose:
    - 2.725
    - 2.625
    - 0.0
    orientation:
    - 0.0
    - 0.0
    - -0.889168
    - 0.457582
    kind: cover
  waypoint24:
    pose:
    - 2.225
    - 1.925
    - 0.0
    orientation:
    - 0.0
    - 0.0
    - 0.136081
    - 0.990698
    kind: cover
  waypoint25:
    pose:
    - 4.725
    - 2.625
    - 0.0
    orientation:
    - 0.0
    - 0.0
    - 0.136081
    - 0.990698
    kind: cover
