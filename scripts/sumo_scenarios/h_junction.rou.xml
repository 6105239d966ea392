<?xml version="1.0" encoding="UTF-8"?>
<!-- (h) A queue at a junction's approach: the fixed-time signal of `jn` (90 s cycle: 42 s
     green, 3 s amber, each way; the approach `w_in` has red from 0 to 45 s, 87 to 135 s and
     so on) holds up about 1 200 vehicles/h coming in on the three-lane approach. Vehicles
     enter in a random lane and change into the lane of their turn (right 0, straight 0 or 1,
     left 2) on the way to the stop line; the cross street queues in its turn. -->
<routes>
  <vType id="car" vClass="passenger" length="4.5" minGap="2.5" maxSpeed="20"
         speedFactor="normc(1.0,0.1,0.7,1.3)" sigma="0.5"/>
  <route id="straight" edges="w_in e_out"/>
  <route id="left" edges="w_in n_out"/>
  <route id="right" edges="w_in s_out"/>
  <route id="ns" edges="n_in s_out"/>
  <route id="sn" edges="s_in n_out"/>
  <flow id="straight" type="car" route="straight" begin="0" end="300" vehsPerHour="700"
        departLane="random" departSpeed="desired" departPos="base"/>
  <flow id="left" type="car" route="left" begin="0" end="300" vehsPerHour="250"
        departLane="random" departSpeed="desired" departPos="base"/>
  <flow id="right" type="car" route="right" begin="0" end="300" vehsPerHour="250"
        departLane="random" departSpeed="desired" departPos="base"/>
  <flow id="ns" type="car" route="ns" begin="0" end="300" vehsPerHour="300"
        departLane="best" departSpeed="desired" departPos="base"/>
  <flow id="sn" type="car" route="sn" begin="0" end="300" vehsPerHour="300"
        departLane="best" departSpeed="desired" departPos="base"/>
</routes>
