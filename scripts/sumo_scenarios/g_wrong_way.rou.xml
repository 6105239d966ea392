<?xml version="1.0" encoding="UTF-8"?>
<!-- (g) Two-way traffic, 200 vehicles/h per lane, nobody changing lanes; at 40 s `ghost`
     enters the eastbound carriageway's left lane driving west at 20 m/s, for about 50 s. -->
<routes>
  <vType id="car" vClass="passenger" length="4.5" minGap="2.5" maxSpeed="30"
         speedFactor="1" speedDev="0" sigma="0"
         lcStrategic="0" lcCooperative="0" lcSpeedGain="0" lcKeepRight="0"/>
  <route id="re" edges="east"/>
  <route id="rw" edges="west"/>
  <route id="rg" edges="ghost"/>
  <flow id="e0" type="car" route="re" begin="0" end="130" vehsPerHour="200"
        departLane="0" departSpeed="desired" departPos="base"/>
  <flow id="e1" type="car" route="re" begin="4" end="130" vehsPerHour="200"
        departLane="1" departSpeed="desired" departPos="base"/>
  <flow id="w0" type="car" route="rw" begin="2" end="130" vehsPerHour="200"
        departLane="0" departSpeed="desired" departPos="base"/>
  <flow id="w1" type="car" route="rw" begin="6" end="130" vehsPerHour="200"
        departLane="1" departSpeed="desired" departPos="base"/>
  <vehicle id="ghost" type="car" route="rg" depart="40" departSpeed="20" departPos="base"/>
</routes>
