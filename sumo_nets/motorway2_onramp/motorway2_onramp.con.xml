<?xml version="1.0" encoding="UTF-8"?>
<!--
  Explicit lane connections. Ramp traffic enters the acceleration lane (accel_0), motorway
  traffic keeps its lanes (accel_1, accel_2). accel_0 has no successor: ramp vehicles must
  change left before the end of the 250 m acceleration section.
-->
<connections xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/connections_file.xsd">
    <connection from="mw_in" to="accel" fromLane="0" toLane="1"/>
    <connection from="mw_in" to="accel" fromLane="1" toLane="2"/>
    <connection from="ramp" to="accel" fromLane="0" toLane="0"/>
    <connection from="accel" to="mw_out" fromLane="1" toLane="0"/>
    <connection from="accel" to="mw_out" fromLane="2" toLane="1"/>
</connections>
