<?xml version="1.0" encoding="UTF-8"?>
<!--
  arterial: 2 km urban arterial along the x axis (west_end -> east_end) with three signalised
  intersections j1, j2, j3 spaced 500 m apart. Each intersection has a north and a south arm
  of 350 m (nodes n1..n3, s1..s3).
-->
<nodes xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/nodes_file.xsd">
    <node id="west_end" x="0.00" y="0.00"/>
    <node id="j1" x="500.00" y="0.00" type="traffic_light" tlType="static"/>
    <node id="j2" x="1000.00" y="0.00" type="traffic_light" tlType="static"/>
    <node id="j3" x="1500.00" y="0.00" type="traffic_light" tlType="static"/>
    <node id="east_end" x="2000.00" y="0.00"/>

    <node id="n1" x="500.00" y="350.00"/>
    <node id="s1" x="500.00" y="-350.00"/>
    <node id="n2" x="1000.00" y="350.00"/>
    <node id="s2" x="1000.00" y="-350.00"/>
    <node id="n3" x="1500.00" y="350.00"/>
    <node id="s3" x="1500.00" y="-350.00"/>
</nodes>
