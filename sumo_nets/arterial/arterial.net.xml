<?xml version="1.0" encoding="UTF-8"?>

<!-- generated on 2026-12-12T17:42:29.644124+00:00 by Eclipse SUMO netconvert 1.28.0
<netconvertConfiguration xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/netconvertConfiguration.xsd">

    <input>
        <node-files value="arterial.nod.xml"/>
        <edge-files value="arterial.edg.xml"/>
        <tllogic-files value="arterial.tll.xml"/>
        <type-files value="arterial.typ.xml"/>
    </input>

    <output>
        <output-file value="arterial.net.xml"/>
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

    <location netOffset="0.00,0.00" convBoundary="0.00,-350.00,2000.00,350.00" origBoundary="0.00,-350.00,2000.00,350.00" projParameter="!"/>

    <type id="arterial" priority="3" numLanes="2" speed="13.89" width="3.20"/>
    <type id="cross" priority="2" numLanes="1" speed="13.89" width="3.20"/>

    <edge id=":j1_0" function="internal">
        <lane id=":j1_0_0" index="0" speed="6.51" length="9.03" width="3.20" shape="498.40,10.40 498.05,7.95 497.00,6.20 495.25,5.15 492.80,4.80"/>
    </edge>
    <edge id=":j1_1" function="internal">
        <lane id=":j1_1_0" index="0" speed="13.89" length="20.80" width="3.20" shape="498.40,10.40 498.40,-10.40"/>
    </edge>
    <edge id=":j1_2" function="internal">
        <lane id=":j1_2_0" index="0" speed="8.67" length="5.56" width="3.20" shape="498.40,10.40 498.95,5.15 499.06,4.89"/>
    </edge>
    <edge id=":j1_14" function="internal">
        <lane id=":j1_14_0" index="0" speed="8.67" length="11.29" width="3.20" shape="499.06,4.89 500.60,1.40 503.35,-0.85 507.20,-1.60"/>
    </edge>
    <edge id=":j1_3" function="internal">
        <lane id=":j1_3_0" index="0" speed="6.51" length="9.03" width="3.20" shape="507.20,4.80 504.75,5.15 503.00,6.20 501.95,7.95 501.60,10.40"/>
    </edge>
    <edge id=":j1_4" function="internal">
        <lane id=":j1_4_0" index="0" speed="13.89" length="14.40" width="3.20" shape="507.20,4.80 492.80,4.80"/>
        <lane id=":j1_4_1" index="1" speed="13.89" length="14.40" width="3.20" shape="507.20,1.60 492.80,1.60"/>
    </edge>
    <edge id=":j1_6" function="internal">
        <lane id=":j1_6_0" index="0" speed="8.67" length="3.71" width="3.20" shape="507.20,1.60 503.56,0.89"/>
    </edge>
    <edge id=":j1_15" function="internal">
        <lane id=":j1_15_0" index="0" speed="8.67" length="13.14" width="3.20" shape="503.56,0.89 503.35,0.85 500.60,-1.40 498.95,-5.15 498.40,-10.40"/>
    </edge>
    <edge id=":j1_7" function="internal">
        <lane id=":j1_7_0" index="0" speed="6.51" length="9.03" width="3.20" shape="501.60,-10.40 501.95,-7.95 503.00,-6.20 504.75,-5.15 507.20,-4.80"/>
    </edge>
    <edge id=":j1_8" function="internal">
        <lane id=":j1_8_0" index="0" speed="13.89" length="20.80" width="3.20" shape="501.60,-10.40 501.60,10.40"/>
    </edge>
    <edge id=":j1_9" function="internal">
        <lane id=":j1_9_0" index="0" speed="8.67" length="5.56" width="3.20" shape="501.60,-10.40 501.05,-5.15 500.94,-4.89"/>
    </edge>
    <edge id=":j1_16" function="internal">
        <lane id=":j1_16_0" index="0" speed="8.67" length="11.29" width="3.20" shape="500.94,-4.89 499.40,-1.40 496.65,0.85 492.80,1.60"/>
    </edge>
    <edge id=":j1_10" function="internal">
        <lane id=":j1_10_0" index="0" speed="6.51" length="9.03" width="3.20" shape="492.80,-4.80 495.25,-5.15 497.00,-6.20 498.05,-7.95 498.40,-10.40"/>
    </edge>
    <edge id=":j1_11" function="internal">
        <lane id=":j1_11_0" index="0" speed="13.89" length="14.40" width="3.20" shape="492.80,-4.80 507.20,-4.80"/>
        <lane id=":j1_11_1" index="1" speed="13.89" length="14.40" width="3.20" shape="492.80,-1.60 507.20,-1.60"/>
    </edge>
    <edge id=":j1_13" function="internal">
        <lane id=":j1_13_0" index="0" speed="8.67" length="3.71" width="3.20" shape="492.80,-1.60 496.44,-0.89"/>
    </edge>
    <edge id=":j1_17" function="internal">
        <lane id=":j1_17_0" index="0" speed="8.67" length="13.14" width="3.20" shape="496.44,-0.89 496.65,-0.85 499.40,1.40 501.05,5.15 501.60,10.40"/>
    </edge>
    <edge id=":j2_0" function="internal">
        <lane id=":j2_0_0" index="0" speed="6.51" length="9.03" width="3.20" shape="998.40,10.40 998.05,7.95 997.00,6.20 995.25,5.15 992.80,4.80"/>
    </edge>
    <edge id=":j2_1" function="internal">
        <lane id=":j2_1_0" index="0" speed="13.89" length="20.80" width="3.20" shape="998.40,10.40 998.40,-10.40"/>
    </edge>
    <edge id=":j2_2" function="internal">
        <lane id=":j2_2_0" index="0" speed="8.67" length="5.56" width="3.20" shape="998.40,10.40 998.95,5.15 999.06,4.89"/>
    </edge>
    <edge id=":j2_14" function="internal">
        <lane id=":j2_14_0" index="0" speed="8.67" length="11.29" width="3.20" shape="999.06,4.89 1000.60,1.40 1003.35,-0.85 1007.20,-1.60"/>
    </edge>
    <edge id=":j2_3" function="internal">
        <lane id=":j2_3_0" index="0" speed="6.51" length="9.03" width="3.20" shape="1007.20,4.80 1004.75,5.15 1003.00,6.20 1001.95,7.95 1001.60,10.40"/>
    </edge>
    <edge id=":j2_4" function="internal">
        <lane id=":j2_4_0" index="0" speed="13.89" length="14.40" width="3.20" shape="1007.20,4.80 992.80,4.80"/>
        <lane id=":j2_4_1" index="1" speed="13.89" length="14.40" width="3.20" shape="1007.20,1.60 992.80,1.60"/>
    </edge>
    <edge id=":j2_6" function="internal">
        <lane id=":j2_6_0" index="0" speed="8.67" length="3.71" width="3.20" shape="1007.20,1.60 1003.56,0.89"/>
    </edge>
    <edge id=":j2_15" function="internal">
        <lane id=":j2_15_0" index="0" speed="8.67" length="13.14" width="3.20" shape="1003.56,0.89 1003.35,0.85 1000.60,-1.40 998.95,-5.15 998.40,-10.40"/>
    </edge>
    <edge id=":j2_7" function="internal">
        <lane id=":j2_7_0" index="0" speed="6.51" length="9.03" width="3.20" shape="1001.60,-10.40 1001.95,-7.95 1003.00,-6.20 1004.75,-5.15 1007.20,-4.80"/>
    </edge>
    <edge id=":j2_8" function="internal">
        <lane id=":j2_8_0" index="0" speed="13.89" length="20.80" width="3.20" shape="1001.60,-10.40 1001.60,10.40"/>
    </edge>
    <edge id=":j2_9" function="internal">
        <lane id=":j2_9_0" index="0" speed="8.67" length="5.56" width="3.20" shape="1001.60,-10.40 1001.05,-5.15 1000.94,-4.89"/>
    </edge>
    <edge id=":j2_16" function="internal">
        <lane id=":j2_16_0" index="0" speed="8.67" length="11.29" width="3.20" shape="1000.94,-4.89 999.40,-1.40 996.65,0.85 992.80,1.60"/>
    </edge>
    <edge id=":j2_10" function="internal">
        <lane id=":j2_10_0" index="0" speed="6.51" length="9.03" width="3.20" shape="992.80,-4.80 995.25,-5.15 997.00,-6.20 998.05,-7.95 998.40,-10.40"/>
    </edge>
    <edge id=":j2_11" function="internal">
        <lane id=":j2_11_0" index="0" speed="13.89" length="14.40" width="3.20" shape="992.80,-4.80 1007.20,-4.80"/>
        <lane id=":j2_11_1" index="1" speed="13.89" length="14.40" width="3.20" shape="992.80,-1.60 1007.20,-1.60"/>
    </edge>
    <edge id=":j2_13" function="internal">
        <lane id=":j2_13_0" index="0" speed="8.67" length="3.71" width="3.20" shape="992.80,-1.60 996.44,-0.89"/>
    </edge>
    <edge id=":j2_17" function="internal">
        <lane id=":j2_17_0" index="0" speed="8.67" length="13.14" width="3.20" shape="996.44,-0.89 996.65,-0.85 999.40,1.40 1001.05,5.15 1001.60,10.40"/>
    </edge>
    <edge id=":j3_0" function="internal">
        <lane id=":j3_0_0" index="0" speed="6.51" length="9.03" width="3.20" shape="1498.40,10.40 1498.05,7.95 1497.00,6.20 1495.25,5.15 1492.80,4.80"/>
    </edge>
    <edge id=":j3_1" function="internal">
        <lane id=":j3_1_0" index="0" speed="13.89" length="20.80" width="3.20" shape="1498.40,10.40 1498.40,-10.40"/>
    </edge>
    <edge id=":j3_2" function="internal">
        <lane id=":j3_2_0" index="0" speed="8.67" length="5.56" width="3.20" shape="1498.40,10.40 1498.95,5.15 1499.06,4.89"/>
    </edge>
    <edge id=":j3_14" function="internal">
        <lane id=":j3_14_0" index="0" speed="8.67" length="11.29" width="3.20" shape="1499.06,4.89 1500.60,1.40 1503.35,-0.85 1507.20,-1.60"/>
    </edge>
    <edge id=":j3_3" function="internal">
        <lane id=":j3_3_0" index="0" speed="6.51" length="9.03" width="3.20" shape="1507.20,4.80 1504.75,5.15 1503.00,6.20 1501.95,7.95 1501.60,10.40"/>
    </edge>
    <edge id=":j3_4" function="internal">
        <lane id=":j3_4_0" index="0" speed="13.89" length="14.40" width="3.20" shape="1507.20,4.80 1492.80,4.80"/>
        <lane id=":j3_4_1" index="1" speed="13.89" length="14.40" width="3.20" shape="1507.20,1.60 1492.80,1.60"/>
    </edge>
    <edge id=":j3_6" function="internal">
        <lane id=":j3_6_0" index="0" speed="8.67" length="3.71" width="3.20" shape="1507.20,1.60 1503.56,0.89"/>
    </edge>
    <edge id=":j3_15" function="internal">
        <lane id=":j3_15_0" index="0" speed="8.67" length="13.14" width="3.20" shape="1503.56,0.89 1503.35,0.85 1500.60,-1.40 1498.95,-5.15 1498.40,-10.40"/>
    </edge>
    <edge id=":j3_7" function="internal">
        <lane id=":j3_7_0" index="0" speed="6.51" length="9.03" width="3.20" shape="1501.60,-10.40 1501.95,-7.95 1503.00,-6.20 1504.75,-5.15 1507.20,-4.80"/>
    </edge>
    <edge id=":j3_8" function="internal">
        <lane id=":j3_8_0" index="0" speed="13.89" length="20.80" width="3.20" shape="1501.60,-10.40 1501.60,10.40"/>
    </edge>
    <edge id=":j3_9" function="internal">
        <lane id=":j3_9_0" index="0" speed="8.67" length="5.56" width="3.20" shape="1501.60,-10.40 1501.05,-5.15 1500.94,-4.89"/>
    </edge>
    <edge id=":j3_16" function="internal">
        <lane id=":j3_16_0" index="0" speed="8.67" length="11.29" width="3.20" shape="1500.94,-4.89 1499.40,-1.40 1496.65,0.85 1492.80,1.60"/>
    </edge>
    <edge id=":j3_10" function="internal">
        <lane id=":j3_10_0" index="0" speed="6.51" length="9.03" width="3.20" shape="1492.80,-4.80 1495.25,-5.15 1497.00,-6.20 1498.05,-7.95 1498.40,-10.40"/>
    </edge>
    <edge id=":j3_11" function="internal">
        <lane id=":j3_11_0" index="0" speed="13.89" length="14.40" width="3.20" shape="1492.80,-4.80 1507.20,-4.80"/>
        <lane id=":j3_11_1" index="1" speed="13.89" length="14.40" width="3.20" shape="1492.80,-1.60 1507.20,-1.60"/>
    </edge>
    <edge id=":j3_13" function="internal">
        <lane id=":j3_13_0" index="0" speed="8.67" length="3.71" width="3.20" shape="1492.80,-1.60 1496.44,-0.89"/>
    </edge>
    <edge id=":j3_17" function="internal">
        <lane id=":j3_17_0" index="0" speed="8.67" length="13.14" width="3.20" shape="1496.44,-0.89 1496.65,-0.85 1499.40,1.40 1501.05,5.15 1501.60,10.40"/>
    </edge>

    <edge id="eb0" from="west_end" to="j1" priority="3" type="arterial">
        <lane id="eb0_0" index="0" speed="13.89" length="492.80" width="3.20" shape="0.00,-4.80 492.80,-4.80"/>
        <lane id="eb0_1" index="1" speed="13.89" length="492.80" width="3.20" shape="0.00,-1.60 492.80,-1.60"/>
    </edge>
    <edge id="eb1" from="j1" to="j2" priority="3" type="arterial">
        <lane id="eb1_0" index="0" speed="13.89" length="485.60" width="3.20" shape="507.20,-4.80 992.80,-4.80"/>
        <lane id="eb1_1" index="1" speed="13.89" length="485.60" width="3.20" shape="507.20,-1.60 992.80,-1.60"/>
    </edge>
    <edge id="eb2" from="j2" to="j3" priority="3" type="arterial">
        <lane id="eb2_0" index="0" speed="13.89" length="485.60" width="3.20" shape="1007.20,-4.80 1492.80,-4.80"/>
        <lane id="eb2_1" index="1" speed="13.89" length="485.60" width="3.20" shape="1007.20,-1.60 1492.80,-1.60"/>
    </edge>
    <edge id="eb3" from="j3" to="east_end" priority="3" type="arterial">
        <lane id="eb3_0" index="0" speed="13.89" length="492.80" width="3.20" shape="1507.20,-4.80 2000.00,-4.80"/>
        <lane id="eb3_1" index="1" speed="13.89" length="492.80" width="3.20" shape="1507.20,-1.60 2000.00,-1.60"/>
    </edge>
    <edge id="n1_in" from="n1" to="j1" priority="2" type="cross">
        <lane id="n1_in_0" index="0" speed="13.89" length="339.60" width="3.20" shape="498.40,350.00 498.40,10.40"/>
    </edge>
    <edge id="n1_out" from="j1" to="n1" priority="2" type="cross">
        <lane id="n1_out_0" index="0" speed="13.89" length="339.60" width="3.20" shape="501.60,10.40 501.60,350.00"/>
    </edge>
    <edge id="n2_in" from="n2" to="j2" priority="2" type="cross">
        <lane id="n2_in_0" index="0" speed="13.89" length="339.60" width="3.20" shape="998.40,350.00 998.40,10.40"/>
    </edge>
    <edge id="n2_out" from="j2" to="n2" priority="2" type="cross">
        <lane id="n2_out_0" index="0" speed="13.89" length="339.60" width="3.20" shape="1001.60,10.40 1001.60,350.00"/>
    </edge>
    <edge id="n3_in" from="n3" to="j3" priority="2" type="cross">
        <lane id="n3_in_0" index="0" speed="13.89" length="339.60" width="3.20" shape="1498.40,350.00 1498.40,10.40"/>
    </edge>
    <edge id="n3_out" from="j3" to="n3" priority="2" type="cross">
        <lane id="n3_out_0" index="0" speed="13.89" length="339.60" width="3.20" shape="1501.60,10.40 1501.60,350.00"/>
    </edge>
    <edge id="s1_in" from="s1" to="j1" priority="2" type="cross">
        <lane id="s1_in_0" index="0" speed="13.89" length="339.60" width="3.20" shape="501.60,-350.00 501.60,-10.40"/>
    </edge>
    <edge id="s1_out" from="j1" to="s1" priority="2" type="cross">
        <lane id="s1_out_0" index="0" speed="13.89" length="339.60" width="3.20" shape="498.40,-10.40 498.40,-350.00"/>
    </edge>
    <edge id="s2_in" from="s2" to="j2" priority="2" type="cross">
        <lane id="s2_in_0" index="0" speed="13.89" length="339.60" width="3.20" shape="1001.60,-350.00 1001.60,-10.40"/>
    </edge>
    <edge id="s2_out" from="j2" to="s2" priority="2" type="cross">
        <lane id="s2_out_0" index="0" speed="13.89" length="339.60" width="3.20" shape="998.40,-10.40 998.40,-350.00"/>
    </edge>
    <edge id="s3_in" from="s3" to="j3" priority="2" type="cross">
        <lane id="s3_in_0" index="0" speed="13.89" length="339.60" width="3.20" shape="1501.60,-350.00 1501.60,-10.40"/>
    </edge>
    <edge id="s3_out" from="j3" to="s3" priority="2" type="cross">
        <lane id="s3_out_0" index="0" speed="13.89" length="339.60" width="3.20" shape="1498.40,-10.40 1498.40,-350.00"/>
    </edge>
    <edge id="wb0" from="j1" to="west_end" priority="3" type="arterial">
        <lane id="wb0_0" index="0" speed="13.89" length="492.80" width="3.20" shape="492.80,4.80 0.00,4.80"/>
        <lane id="wb0_1" index="1" speed="13.89" length="492.80" width="3.20" shape="492.80,1.60 0.00,1.60"/>
    </edge>
    <edge id="wb1" from="j2" to="j1" priority="3" type="arterial">
        <lane id="wb1_0" index="0" speed="13.89" length="485.60" width="3.20" shape="992.80,4.80 507.20,4.80"/>
        <lane id="wb1_1" index="1" speed="13.89" length="485.60" width="3.20" shape="992.80,1.60 507.20,1.60"/>
    </edge>
    <edge id="wb2" from="j3" to="j2" priority="3" type="arterial">
        <lane id="wb2_0" index="0" speed="13.89" length="485.60" width="3.20" shape="1492.80,4.80 1007.20,4.80"/>
        <lane id="wb2_1" index="1" speed="13.89" length="485.60" width="3.20" shape="1492.80,1.60 1007.20,1.60"/>
    </edge>
    <edge id="wb3" from="east_end" to="j3" priority="3" type="arterial">
        <lane id="wb3_0" index="0" speed="13.89" length="492.80" width="3.20" shape="2000.00,4.80 1507.20,4.80"/>
        <lane id="wb3_1" index="1" speed="13.89" length="492.80" width="3.20" shape="2000.00,1.60 1507.20,1.60"/>
    </edge>

    <tlLogic id="j1" type="static" programID="0" offset="0">
        <phase duration="38" state="rrrGGGgrrrGGGg"/>
        <phase duration="3"  state="rrryyyyrrryyyy"/>
        <phase duration="2"  state="rrrrrrrrrrrrrr"/>
        <phase duration="22" state="GGgrrrrGGgrrrr"/>
        <phase duration="3"  state="yyyrrrryyyrrrr"/>
        <phase duration="2"  state="rrrrrrrrrrrrrr"/>
    </tlLogic>
    <tlLogic id="j2" type="static" programID="0" offset="0">
        <phase duration="38" state="rrrGGGgrrrGGGg"/>
        <phase duration="3"  state="rrryyyyrrryyyy"/>
        <phase duration="2"  state="rrrrrrrrrrrrrr"/>
        <phase duration="22" state="GGgrrrrGGgrrrr"/>
        <phase duration="3"  state="yyyrrrryyyrrrr"/>
        <phase duration="2"  state="rrrrrrrrrrrrrr"/>
    </tlLogic>
    <tlLogic id="j3" type="static" programID="0" offset="0">
        <phase duration="38" state="rrrGGGgrrrGGGg"/>
        <phase duration="3"  state="rrryyyyrrryyyy"/>
        <phase duration="2"  state="rrrrrrrrrrrrrr"/>
        <phase duration="22" state="GGgrrrrGGgrrrr"/>
        <phase duration="3"  state="yyyrrrryyyrrrr"/>
        <phase duration="2"  state="rrrrrrrrrrrrrr"/>
    </tlLogic>

    <junction id="east_end" type="dead_end" x="2000.00" y="0.00" incLanes="eb3_0 eb3_1" intLanes="" shape="2000.00,0.00 2000.00,-6.40 2000.00,0.00"/>
    <junction id="j1" type="traffic_light" x="500.00" y="0.00" incLanes="n1_in_0 wb1_0 wb1_1 s1_in_0 eb0_0 eb0_1" intLanes=":j1_0_0 :j1_1_0 :j1_14_0 :j1_3_0 :j1_4_0 :j1_4_1 :j1_15_0 :j1_7_0 :j1_8_0 :j1_16_0 :j1_10_0 :j1_11_0 :j1_11_1 :j1_17_0" shape="496.80,10.40 503.20,10.40 503.64,8.18 504.20,7.40 504.98,6.84 505.98,6.51 507.20,6.40 507.20,-6.40 504.98,-6.84 504.20,-7.40 503.64,-8.18 503.31,-9.18 503.20,-10.40 496.80,-10.40 496.36,-8.18 495.80,-7.40 495.02,-6.84 494.02,-6.51 492.80,-6.40 492.80,6.40 495.02,6.84 495.80,7.40 496.36,8.18 496.69,9.18">
        <request index="0"  response="00000000110000" foes="00000000110000" cont="0"/>
        <request index="1"  response="11110001110000" foes="11111001110000" cont="0"/>
        <request index="2"  response="11100101110000" foes="11100101110000" cont="1"/>
        <request index="3"  response="00000000000000" foes="10000100000000" cont="0"/>
        <request index="4"  response="00000000000100" foes="10001100000111" cont="0"/>
        <request index="5"  response="00001000000100" foes="10001100000111" cont="0"/>
        <request index="6"  response="01111000000100" foes="01111100000110" cont="1"/>
        <request index="7"  response="01100000000000" foes="01100000000000" cont="0"/>
        <request index="8"  response="11100001111000" foes="11100001111100" cont="0"/>
        <request index="9"  response="11100001110010" foes="11100001110010" cont="1"/>
        <request index="10" response="00000000000000" foes="00000001000010" cont="0"/>
        <request index="11" response="00001000000000" foes="00001111000110" cont="0"/>
        <request index="12" response="00001000000100" foes="00001111000110" cont="0"/>
        <request index="13" response="00001000111100" foes="00001100111110" cont="1"/>
    </junction>
    <junction id="j2" type="traffic_light" x="1000.00" y="0.00" incLanes="n2_in_0 wb2_0 wb2_1 s2_in_0 eb1_0 eb1_1" intLanes=":j2_0_0 :j2_1_0 :j2_14_0 :j2_3_0 :j2_4_0 :j2_4_1 :j2_15_0 :j2_7_0 :j2_8_0 :j2_16_0 :j2_10_0 :j2_11_0 :j2_11_1 :j2_17_0" shape="996.80,10.40 1003.20,10.40 1003.64,8.18 1004.20,7.40 1004.98,6.84 1005.98,6.51 1007.20,6.40 1007.20,-6.40 1004.98,-6.84 1004.20,-7.40 1003.64,-8.18 1003.31,-9.18 1003.20,-10.40 996.80,-10.40 996.36,-8.18 995.80,-7.40 995.02,-6.84 994.02,-6.51 992.80,-6.40 992.80,6.40 995.02,6.84 995.80,7.40 996.36,8.18 996.69,9.18">
        <request index="0"  response="00000000110000" foes="00000000110000" cont="0"/>
        <request index="1"  response="11110001110000" foes="11111001110000" cont="0"/>
        <request index="2"  response="11100101110000" foes="11100101110000" cont="1"/>
        <request index="3"  response="00000000000000" foes="10000100000000" cont="0"/>
        <request index="4"  response="00000000000100" foes="10001100000111" cont="0"/>
        <request index="5"  response="00001000000100" foes="10001100000111" cont="0"/>
        <request index="6"  response="01111000000100" foes="01111100000110" cont="1"/>
        <request index="7"  response="01100000000000" foes="01100000000000" cont="0"/>
        <request index="8"  response="11100001111000" foes="11100001111100" cont="0"/>
        <request index="9"  response="11100001110010" foes="11100001110010" cont="1"/>
        <request index="10" response="00000000000000" foes="00000001000010" cont="0"/>
        <request index="11" response="00001000000000" foes="00001111000110" cont="0"/>
        <request index="12" response="00001000000100" foes="00001111000110" cont="0"/>
        <request index="13" response="00001000111100" foes="00001100111110" cont="1"/>
    </junction>
    <junction id="j3" type="traffic_light" x="1500.00" y="0.00" incLanes="n3_in_0 wb3_0 wb3_1 s3_in_0 eb2_0 eb2_1" intLanes=":j3_0_0 :j3_1_0 :j3_14_0 :j3_3_0 :j3_4_0 :j3_4_1 :j3_15_0 :j3_7_0 :j3_8_0 :j3_16_0 :j3_10_0 :j3_11_0 :j3_11_1 :j3_17_0" shape="1496.80,10.40 1503.20,10.40 1503.64,8.18 1504.20,7.40 1504.98,6.84 1505.98,6.51 1507.20,6.40 1507.20,-6.40 1504.98,-6.84 1504.20,-7.40 1503.64,-8.18 1503.31,-9.18 1503.20,-10.40 1496.80,-10.40 1496.36,-8.18 1495.80,-7.40 1495.02,-6.84 1494.02,-6.51 1492.80,-6.40 1492.80,6.40 1495.02,6.84 1495.80,7.40 1496.36,8.18 1496.69,9.18">
        <request index="0"  response="00000000110000" foes="00000000110000" cont="0"/>
        <request index="1"  response="11110001110000" foes="11111001110000" cont="0"/>
        <request index="2"  response="11100101110000" foes="11100101110000" cont="1"/>
        <request index="3"  response="00000000000000" foes="10000100000000" cont="0"/>
        <request index="4"  response="00000000000100" foes="10001100000111" cont="0"/>
        <request index="5"  response="00001000000100" foes="10001100000111" cont="0"/>
        <request index="6"  response="01111000000100" foes="01111100000110" cont="1"/>
        <request index="7"  response="01100000000000" foes="01100000000000" cont="0"/>
        <request index="8"  response="11100001111000" foes="11100001111100" cont="0"/>
        <request index="9"  response="11100001110010" foes="11100001110010" cont="1"/>
        <request index="10" response="00000000000000" foes="00000001000010" cont="0"/>
        <request index="11" response="00001000000000" foes="00001111000110" cont="0"/>
        <request index="12" response="00001000000100" foes="00001111000110" cont="0"/>
        <request index="13" response="00001000111100" foes="00001100111110" cont="1"/>
    </junction>
    <junction id="n1" type="dead_end" x="500.00" y="350.00" incLanes="n1_out_0" intLanes="" shape="500.00,350.00 503.20,350.00 500.00,350.00"/>
    <junction id="n2" type="dead_end" x="1000.00" y="350.00" incLanes="n2_out_0" intLanes="" shape="1000.00,350.00 1003.20,350.00 1000.00,350.00"/>
    <junction id="n3" type="dead_end" x="1500.00" y="350.00" incLanes="n3_out_0" intLanes="" shape="1500.00,350.00 1503.20,350.00 1500.00,350.00"/>
    <junction id="s1" type="dead_end" x="500.00" y="-350.00" incLanes="s1_out_0" intLanes="" shape="500.00,-350.00 496.80,-350.00 500.00,-350.00"/>
    <junction id="s2" type="dead_end" x="1000.00" y="-350.00" incLanes="s2_out_0" intLanes="" shape="1000.00,-350.00 996.80,-350.00 1000.00,-350.00"/>
    <junction id="s3" type="dead_end" x="1500.00" y="-350.00" incLanes="s3_out_0" intLanes="" shape="1500.00,-350.00 1496.80,-350.00 1500.00,-350.00"/>
    <junction id="west_end" type="dead_end" x="0.00" y="0.00" incLanes="wb0_0 wb0_1" intLanes="" shape="0.00,0.00 0.00,6.40 0.00,0.00"/>

    <junction id=":j1_14_0" type="internal" x="499.06" y="4.89" incLanes=":j1_2_0 s1_in_0" intLanes=":j1_4_0 :j1_4_1 :j1_6_0 :j1_7_0 :j1_8_0 :j1_11_0 :j1_11_1 :j1_13_0"/>
    <junction id=":j1_15_0" type="internal" x="503.56" y="0.89" incLanes=":j1_6_0 eb0_0 eb0_1" intLanes=":j1_1_0 :j1_2_0 :j1_8_0 :j1_9_0 :j1_10_0 :j1_11_0 :j1_11_1"/>
    <junction id=":j1_16_0" type="internal" x="500.94" y="-4.89" incLanes=":j1_9_0 n1_in_0" intLanes=":j1_0_0 :j1_1_0 :j1_4_0 :j1_4_1 :j1_6_0 :j1_11_0 :j1_11_1 :j1_13_0"/>
    <junction id=":j1_17_0" type="internal" x="496.44" y="-0.89" incLanes=":j1_13_0 wb1_0 wb1_1" intLanes=":j1_1_0 :j1_2_0 :j1_3_0 :j1_4_0 :j1_4_1 :j1_8_0 :j1_9_0"/>
    <junction id=":j2_14_0" type="internal" x="999.06" y="4.89" incLanes=":j2_2_0 s2_in_0" intLanes=":j2_4_0 :j2_4_1 :j2_6_0 :j2_7_0 :j2_8_0 :j2_11_0 :j2_11_1 :j2_13_0"/>
    <junction id=":j2_15_0" type="internal" x="1003.56" y="0.89" incLanes=":j2_6_0 eb1_0 eb1_1" intLanes=":j2_1_0 :j2_2_0 :j2_8_0 :j2_9_0 :j2_10_0 :j2_11_0 :j2_11_1"/>
    <junction id=":j2_16_0" type="internal" x="1000.94" y="-4.89" incLanes=":j2_9_0 n2_in_0" intLanes=":j2_0_0 :j2_1_0 :j2_4_0 :j2_4_1 :j2_6_0 :j2_11_0 :j2_11_1 :j2_13_0"/>
    <junction id=":j2_17_0" type="internal" x="996.44" y="-0.89" incLanes=":j2_13_0 wb2_0 wb2_1" intLanes=":j2_1_0 :j2_2_0 :j2_3_0 :j2_4_0 :j2_4_1 :j2_8_0 :j2_9_0"/>
    <junction id=":j3_14_0" type="internal" x="1499.06" y="4.89" incLanes=":j3_2_0 s3_in_0" intLanes=":j3_4_0 :j3_4_1 :j3_6_0 :j3_7_0 :j3_8_0 :j3_11_0 :j3_11_1 :j3_13_0"/>
    <junction id=":j3_15_0" type="internal" x="1503.56" y="0.89" incLanes=":j3_6_0 eb2_0 eb2_1" intLanes=":j3_1_0 :j3_2_0 :j3_8_0 :j3_9_0 :j3_10_0 :j3_11_0 :j3_11_1"/>
    <junction id=":j3_16_0" type="internal" x="1500.94" y="-4.89" incLanes=":j3_9_0 n3_in_0" intLanes=":j3_0_0 :j3_1_0 :j3_4_0 :j3_4_1 :j3_6_0 :j3_11_0 :j3_11_1 :j3_13_0"/>
    <junction id=":j3_17_0" type="internal" x="1496.44" y="-0.89" incLanes=":j3_13_0 wb3_0 wb3_1" intLanes=":j3_1_0 :j3_2_0 :j3_3_0 :j3_4_0 :j3_4_1 :j3_8_0 :j3_9_0"/>

    <connection from="eb0" to="s1_out" fromLane="0" toLane="0" via=":j1_10_0" tl="j1" linkIndex="10" dir="r" state="O"/>
    <connection from="eb0" to="eb1" fromLane="0" toLane="0" via=":j1_11_0" tl="j1" linkIndex="11" dir="s" state="O"/>
    <connection from="eb0" to="eb1" fromLane="1" toLane="1" via=":j1_11_1" tl="j1" linkIndex="12" dir="s" state="O"/>
    <connection from="eb0" to="n1_out" fromLane="1" toLane="0" via=":j1_13_0" tl="j1" linkIndex="13" dir="l" state="o"/>
    <connection from="eb1" to="s2_out" fromLane="0" toLane="0" via=":j2_10_0" tl="j2" linkIndex="10" dir="r" state="O"/>
    <connection from="eb1" to="eb2" fromLane="0" toLane="0" via=":j2_11_0" tl="j2" linkIndex="11" dir="s" state="O"/>
    <connection from="eb1" to="eb2" fromLane="1" toLane="1" via=":j2_11_1" tl="j2" linkIndex="12" dir="s" state="O"/>
    <connection from="eb1" to="n2_out" fromLane="1" toLane="0" via=":j2_13_0" tl="j2" linkIndex="13" dir="l" state="o"/>
    <connection from="eb2" to="s3_out" fromLane="0" toLane="0" via=":j3_10_0" tl="j3" linkIndex="10" dir="r" state="O"/>
    <connection from="eb2" to="eb3" fromLane="0" toLane="0" via=":j3_11_0" tl="j3" linkIndex="11" dir="s" state="O"/>
    <connection from="eb2" to="eb3" fromLane="1" toLane="1" via=":j3_11_1" tl="j3" linkIndex="12" dir="s" state="O"/>
    <connection from="eb2" to="n3_out" fromLane="1" toLane="0" via=":j3_13_0" tl="j3" linkIndex="13" dir="l" state="o"/>
    <connection from="n1_in" to="wb0" fromLane="0" toLane="0" via=":j1_0_0" tl="j1" linkIndex="0" dir="r" state="o"/>
    <connection from="n1_in" to="s1_out" fromLane="0" toLane="0" via=":j1_1_0" tl="j1" linkIndex="1" dir="s" state="o"/>
    <connection from="n1_in" to="eb1" fromLane="0" toLane="1" via=":j1_2_0" tl="j1" linkIndex="2" dir="l" state="o"/>
    <connection from="n2_in" to="wb1" fromLane="0" toLane="0" via=":j2_0_0" tl="j2" linkIndex="0" dir="r" state="o"/>
    <connection from="n2_in" to="s2_out" fromLane="0" toLane="0" via=":j2_1_0" tl="j2" linkIndex="1" dir="s" state="o"/>
    <connection from="n2_in" to="eb2" fromLane="0" toLane="1" via=":j2_2_0" tl="j2" linkIndex="2" dir="l" state="o"/>
    <connection from="n3_in" to="wb2" fromLane="0" toLane="0" via=":j3_0_0" tl="j3" linkIndex="0" dir="r" state="o"/>
    <connection from="n3_in" to="s3_out" fromLane="0" toLane="0" via=":j3_1_0" tl="j3" linkIndex="1" dir="s" state="o"/>
    <connection from="n3_in" to="eb3" fromLane="0" toLane="1" via=":j3_2_0" tl="j3" linkIndex="2" dir="l" state="o"/>
    <connection from="s1_in" to="eb1" fromLane="0" toLane="0" via=":j1_7_0" tl="j1" linkIndex="7" dir="r" state="o"/>
    <connection from="s1_in" to="n1_out" fromLane="0" toLane="0" via=":j1_8_0" tl="j1" linkIndex="8" dir="s" state="o"/>
    <connection from="s1_in" to="wb0" fromLane="0" toLane="1" via=":j1_9_0" tl="j1" linkIndex="9" dir="l" state="o"/>
    <connection from="s2_in" to="eb2" fromLane="0" toLane="0" via=":j2_7_0" tl="j2" linkIndex="7" dir="r" state="o"/>
    <connection from="s2_in" to="n2_out" fromLane="0" toLane="0" via=":j2_8_0" tl="j2" linkIndex="8" dir="s" state="o"/>
    <connection from="s2_in" to="wb1" fromLane="0" toLane="1" via=":j2_9_0" tl="j2" linkIndex="9" dir="l" state="o"/>
    <connection from="s3_in" to="eb3" fromLane="0" toLane="0" via=":j3_7_0" tl="j3" linkIndex="7" dir="r" state="o"/>
    <connection from="s3_in" to="n3_out" fromLane="0" toLane="0" via=":j3_8_0" tl="j3" linkIndex="8" dir="s" state="o"/>
    <connection from="s3_in" to="wb2" fromLane="0" toLane="1" via=":j3_9_0" tl="j3" linkIndex="9" dir="l" state="o"/>
    <connection from="wb1" to="n1_out" fromLane="0" toLane="0" via=":j1_3_0" tl="j1" linkIndex="3" dir="r" state="O"/>
    <connection from="wb1" to="wb0" fromLane="0" toLane="0" via=":j1_4_0" tl="j1" linkIndex="4" dir="s" state="O"/>
    <connection from="wb1" to="wb0" fromLane="1" toLane="1" via=":j1_4_1" tl="j1" linkIndex="5" dir="s" state="O"/>
    <connection from="wb1" to="s1_out" fromLane="1" toLane="0" via=":j1_6_0" tl="j1" linkIndex="6" dir="l" state="o"/>
    <connection from="wb2" to="n2_out" fromLane="0" toLane="0" via=":j2_3_0" tl="j2" linkIndex="3" dir="r" state="O"/>
    <connection from="wb2" to="wb1" fromLane="0" toLane="0" via=":j2_4_0" tl="j2" linkIndex="4" dir="s" state="O"/>
    <connection from="wb2" to="wb1" fromLane="1" toLane="1" via=":j2_4_1" tl="j2" linkIndex="5" dir="s" state="O"/>
    <connection from="wb2" to="s2_out" fromLane="1" toLane="0" via=":j2_6_0" tl="j2" linkIndex="6" dir="l" state="o"/>
    <connection from="wb3" to="n3_out" fromLane="0" toLane="0" via=":j3_3_0" tl="j3" linkIndex="3" dir="r" state="O"/>
    <connection from="wb3" to="wb2" fromLane="0" toLane="0" via=":j3_4_0" tl="j3" linkIndex="4" dir="s" state="O"/>
    <connection from="wb3" to="wb2" fromLane="1" toLane="1" via=":j3_4_1" tl="j3" linkIndex="5" dir="s" state="O"/>
    <connection from="wb3" to="s3_out" fromLane="1" toLane="0" via=":j3_6_0" tl="j3" linkIndex="6" dir="l" state="o"/>

    <connection from=":j1_0" to="wb0" fromLane="0" toLane="0" dir="r" state="M"/>
    <connection from=":j1_1" to="s1_out" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":j1_2" to="eb1" fromLane="0" toLane="1" via=":j1_14_0" dir="l" state="m"/>
    <connection from=":j1_14" to="eb1" fromLane="0" toLane="1" dir="l" state="M"/>
    <connection from=":j1_3" to="n1_out" fromLane="0" toLane="0" dir="r" state="M"/>
    <connection from=":j1_4" to="wb0" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":j1_4" to="wb0" fromLane="1" toLane="1" dir="s" state="M"/>
    <connection from=":j1_6" to="s1_out" fromLane="0" toLane="0" via=":j1_15_0" dir="l" state="m"/>
    <connection from=":j1_15" to="s1_out" fromLane="0" toLane="0" dir="l" state="M"/>
    <connection from=":j1_7" to="eb1" fromLane="0" toLane="0" dir="r" state="M"/>
    <connection from=":j1_8" to="n1_out" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":j1_9" to="wb0" fromLane="0" toLane="1" via=":j1_16_0" dir="l" state="m"/>
    <connection from=":j1_16" to="wb0" fromLane="0" toLane="1" dir="l" state="M"/>
    <connection from=":j1_10" to="s1_out" fromLane="0" toLane="0" dir="r" state="M"/>
    <connection from=":j1_11" to="eb1" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":j1_11" to="eb1" fromLane="1" toLane="1" dir="s" state="M"/>
    <connection from=":j1_13" to="n1_out" fromLane="0" toLane="0" via=":j1_17_0" dir="l" state="m"/>
    <connection from=":j1_17" to="n1_out" fromLane="0" toLane="0" dir="l" state="M"/>
    <connection from=":j2_0" to="wb1" fromLane="0" toLane="0" dir="r" state="M"/>
    <connection from=":j2_1" to="s2_out" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":j2_2" to="eb2" fromLane="0" toLane="1" via=":j2_14_0" dir="l" state="m"/>
    <connection from=":j2_14" to="eb2" fromLane="0" toLane="1" dir="l" state="M"/>
    <connection from=":j2_3" to="n2_out" fromLane="0" toLane="0" dir="r" state="M"/>
    <connection from=":j2_4" to="wb1" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":j2_4" to="wb1" fromLane="1" toLane="1" dir="s" state="M"/>
    <connection from=":j2_6" to="s2_out" fromLane="0" toLane="0" via=":j2_15_0" dir="l" state="m"/>
    <connection from=":j2_15" to="s2_out" fromLane="0" toLane="0" dir="l" state="M"/>
    <connection from=":j2_7" to="eb2" fromLane="0" toLane="0" dir="r" state="M"/>
    <connection from=":j2_8" to="n2_out" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":j2_9" to="wb1" fromLane="0" toLane="1" via=":j2_16_0" dir="l" state="m"/>
    <connection from=":j2_16" to="wb1" fromLane="0" toLane="1" dir="l" state="M"/>
    <connection from=":j2_10" to="s2_out" fromLane="0" toLane="0" dir="r" state="M"/>
    <connection from=":j2_11" to="eb2" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":j2_11" to="eb2" fromLane="1" toLane="1" dir="s" state="M"/>
    <connection from=":j2_13" to="n2_out" fromLane="0" toLane="0" via=":j2_17_0" dir="l" state="m"/>
    <connection from=":j2_17" to="n2_out" fromLane="0" toLane="0" dir="l" state="M"/>
    <connection from=":j3_0" to="wb2" fromLane="0" toLane="0" dir="r" state="M"/>
    <connection from=":j3_1" to="s3_out" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":j3_2" to="eb3" fromLane="0" toLane="1" via=":j3_14_0" dir="l" state="m"/>
    <connection from=":j3_14" to="eb3" fromLane="0" toLane="1" dir="l" state="M"/>
    <connection from=":j3_3" to="n3_out" fromLane="0" toLane="0" dir="r" state="M"/>
    <connection from=":j3_4" to="wb2" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":j3_4" to="wb2" fromLane="1" toLane="1" dir="s" state="M"/>
    <connection from=":j3_6" to="s3_out" fromLane="0" toLane="0" via=":j3_15_0" dir="l" state="m"/>
    <connection from=":j3_15" to="s3_out" fromLane="0" toLane="0" dir="l" state="M"/>
    <connection from=":j3_7" to="eb3" fromLane="0" toLane="0" dir="r" state="M"/>
    <connection from=":j3_8" to="n3_out" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":j3_9" to="wb2" fromLane="0" toLane="1" via=":j3_16_0" dir="l" state="m"/>
    <connection from=":j3_16" to="wb2" fromLane="0" toLane="1" dir="l" state="M"/>
    <connection from=":j3_10" to="s3_out" fromLane="0" toLane="0" dir="r" state="M"/>
    <connection from=":j3_11" to="eb3" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":j3_11" to="eb3" fromLane="1" toLane="1" dir="s" state="M"/>
    <connection from=":j3_13" to="n3_out" fromLane="0" toLane="0" via=":j3_17_0" dir="l" state="m"/>
    <connection from=":j3_17" to="n3_out" fromLane="0" toLane="0" dir="l" state="M"/>

</net>
