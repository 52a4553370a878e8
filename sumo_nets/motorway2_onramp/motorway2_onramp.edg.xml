<?xml version="1.0" encoding="UTF-8"?>
<!--
  Motorway lanes are 3.5 m wide, 120 km/h. Default spreadType "right" keeps the left (median)
  border of all motorway edges aligned, so the extra lane of "accel" is added on the right.
-->
<edges xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/edges_file.xsd">
    <edge id="mw_in" from="mw_start" to="merge" priority="10" numLanes="2" speed="33.33" width="3.50"/>
    <!-- the ramp's last 80 m run parallel to the motorway, right next to accel_0 -->
    <edge id="ramp" from="ramp_start" to="merge" priority="5" numLanes="1" speed="22.00" width="3.50"
          shape="1110.00,-90.00 1300.00,-20.00 1420.00,-7.00 1500.00,-7.00"/>
    <!-- acceleration section: lane 0 is the acceleration lane and ends at accel_end -->
    <edge id="accel" from="merge" to="accel_end" priority="10" numLanes="3" speed="33.33" width="3.50"/>
    <edge id="mw_out" from="accel_end" to="mw_end" priority="10" numLanes="2" speed="33.33" width="3.50"/>
</edges>
