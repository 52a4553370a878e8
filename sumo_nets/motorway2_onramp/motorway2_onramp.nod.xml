<?xml version="1.0" encoding="UTF-8"?>
<!--
  motorway2_onramp: 2-lane motorway (3 km) with a single-lane on-ramp joining at "merge".
  x is the distance along the motorway in metres; the ramp approaches from the right (y < 0).
-->
<nodes xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/nodes_file.xsd">
    <node id="mw_start" x="0.00" y="0.00"/>
    <node id="ramp_start" x="1110.00" y="-90.00"/>
    <node id="merge" x="1500.00" y="0.00" type="priority"/>
    <node id="accel_end" x="1755.00" y="0.00" type="priority"/>
    <node id="mw_end" x="3000.00" y="0.00"/>
</nodes>
