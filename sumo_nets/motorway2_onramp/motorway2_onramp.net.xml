<?xml version="1.0" encoding="UTF-8"?>

<!-- generated on 2026-12-12T17:42:29.514856+00:00 by Eclipse SUMO netconvert 1.28.0
<netconvertConfiguration xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/netconvertConfiguration.xsd">

    <input>
        <node-files value="motorway2_onramp.nod.xml"/>
        <edge-files value="motorway2_onramp.edg.xml"/>
        <connection-files value="motorway2_onramp.con.xml"/>
    </input>

    <output>
        <output-file value="motorway2_onramp.net.xml"/>
    </output>

    <processing>
        <offset.disable-normalization value="true"/>
    </processing>

    <junctions>
        <no-turnarounds value="true"/>
    </junctions>

</netconvertConfiguration>
-->

<net version="1.20" junctionCornerDetail="5" limitTurnSpeed="5.50" xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/net_file.xsd">

    <location netOffset="0.00,0.00" convBoundary="0.00,-90.00,3000.00,0.00" origBoundary="0.00,-90.00,3000.00,0.00" projParameter="!"/>

    <edge id=":accel_end_0" function="internal">
        <lane id=":accel_end_0_0" index="0" speed="33.33" length="8.00" width="3.50" shape="1751.00,-5.25 1759.00,-5.25"/>
        <lane id=":accel_end_0_1" index="1" speed="33.33" length="8.00" width="3.50" shape="1751.00,-1.75 1759.00,-1.75"/>
    </edge>
    <edge id=":merge_0" function="internal">
        <lane id=":merge_0_0" index="0" speed="33.33" length="3.00" width="3.50" shape="1498.50,-5.25 1501.50,-5.25"/>
        <lane id=":merge_0_1" index="1" speed="33.33" length="3.00" width="3.50" shape="1498.50,-1.75 1501.50,-1.75"/>
    </edge>
    <edge id=":merge_2" function="internal">
        <lane id=":merge_2_0" index="0" speed="27.66" length="3.00" width="3.50" shape="1498.50,-8.75 1501.50,-8.75"/>
    </edge>

    <edge id="accel" from="merge" to="accel_end" priority="10">
        <lane id="accel_0" index="0" speed="33.33" length="249.50" width="3.50" acceleration="1" shape="1501.50,-8.75 1751.00,-8.75"/>
        <lane id="accel_1" index="1" speed="33.33" length="249.50" width="3.50" shape="1501.50,-5.25 1751.00,-5.25"/>
        <lane id="accel_2" index="2" speed="33.33" length="249.50" width="3.50" shape="1501.50,-1.75 1751.00,-1.75"/>
    </edge>
    <edge id="mw_in" from="mw_start" to="merge" priority="10">
        <lane id="mw_in_0" index="0" speed="33.33" length="1498.50" width="3.50" shape="0.00,-5.25 1498.50,-5.25"/>
        <lane id="mw_in_1" index="1" speed="33.33" length="1498.50" width="3.50" shape="0.00,-1.75 1498.50,-1.75"/>
    </edge>
    <edge id="mw_out" from="accel_end" to="mw_end" priority="10">
        <lane id="mw_out_0" index="0" speed="33.33" length="1241.00" width="3.50" shape="1759.00,-5.25 3000.00,-5.25"/>
        <lane id="mw_out_1" index="1" speed="33.33" length="1241.00" width="3.50" shape="1759.00,-1.75 3000.00,-1.75"/>
    </edge>
    <edge id="ramp" from="ramp_start" to="merge" priority="5" shape="1110.00,-90.00 1300.00,-20.00 1420.00,-7.00 1500.00,-7.00">
        <lane id="ramp_0" index="0" speed="22.00" length="401.07" width="3.50" shape="1110.60,-91.64 1300.40,-21.72 1420.09,-8.75 1498.50,-8.75"/>
    </edge>

    <junction id="accel_end" type="priority" x="1755.00" y="0.00" incLanes="accel_0 accel_1 accel_2" intLanes=":accel_end_0_0 :accel_end_0_1" shape="1759.00,0.00 1759.00,-7.00 1755.96,-7.91 1754.04,-9.59 1752.81,-10.24 1751.00,-10.50 1751.00,0.00">
        <request index="0" response="00" foes="00" cont="0"/>
        <request index="1" response="00" foes="00" cont="0"/>
    </junction>
    <junction id="merge" type="priority" x="1500.00" y="0.00" incLanes="mw_in_0 mw_in_1 ramp_0" intLanes=":merge_0_0 :merge_0_1 :merge_2_0" shape="1501.50,0.00 1501.50,-10.50 1498.50,-10.50 1498.50,0.00">
        <request index="0" response="000" foes="000" cont="0"/>
        <request index="1" response="000" foes="000" cont="0"/>
        <request index="2" response="000" foes="000" cont="0"/>
    </junction>
    <junction id="mw_end" type="dead_end" x="3000.00" y="0.00" incLanes="mw_out_0 mw_out_1" intLanes="" shape="3000.00,-7.00 3000.00,0.00"/>
    <junction id="mw_start" type="dead_end" x="0.00" y="0.00" incLanes="" intLanes="" shape="0.00,0.00 0.00,-7.00"/>
    <junction id="ramp_start" type="dead_end" x="1110.00" y="-90.00" incLanes="" intLanes="" shape="1110.00,-90.00 1111.21,-93.28"/>

    <connection from="accel" to="mw_out" fromLane="1" toLane="0" via=":accel_end_0_0" dir="s" state="M"/>
    <connection from="accel" to="mw_out" fromLane="2" toLane="1" via=":accel_end_0_1" dir="s" state="M"/>
    <connection from="mw_in" to="accel" fromLane="0" toLane="1" via=":merge_0_0" dir="s" state="M"/>
    <connection from="mw_in" to="accel" fromLane="1" toLane="2" via=":merge_0_1" dir="s" state="M"/>
    <connection from="ramp" to="accel" fromLane="0" toLane="0" via=":merge_2_0" dir="s" state="M"/>

    <connection from=":accel_end_0" to="mw_out" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":accel_end_0" to="mw_out" fromLane="1" toLane="1" dir="s" state="M"/>
    <connection from=":merge_0" to="accel" fromLane="0" toLane="1" dir="s" state="M"/>
    <connection from=":merge_0" to="accel" fromLane="1" toLane="2" dir="s" state="M"/>
    <connection from=":merge_2" to="accel" fromLane="0" toLane="0" dir="s" state="M"/>

</net>
