<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fixed-time programs for j1, j2, j3: 70 s cycle, no offsets between the intersections.
    38 s arterial green, 3 s yellow, 2 s all-red, 22 s cross-street green, 3 s yellow, 2 s all-red.
  Left turns are permissive ("g": yield to oncoming traffic).

  Link indices (same at every junction jK, as assigned by netconvert for this geometry):
     0- 2  nK_in    right, straight, left
     3- 6  westbound arterial  right (lane 0), straight (lane 0), straight (lane 1), left (lane 1)
     7- 9  sK_in    right, straight, left
    10-13  eastbound arterial  right (lane 0), straight (lane 0), straight (lane 1), left (lane 1)
  netconvert rejects the file if the number of links changes (state length mismatch).
-->
<tlLogics xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/tllogic_file.xsd">
    <tlLogic id="j1" type="static" programID="0" offset="0">
        <phase duration="38" state="rrrGGGgrrrGGGg"/>
        <phase duration="3" state="rrryyyyrrryyyy"/>
        <phase duration="2" state="rrrrrrrrrrrrrr"/>
        <phase duration="22" state="GGgrrrrGGgrrrr"/>
        <phase duration="3" state="yyyrrrryyyrrrr"/>
        <phase duration="2" state="rrrrrrrrrrrrrr"/>
    </tlLogic>
    <tlLogic id="j2" type="static" programID="0" offset="0">
        <phase duration="38" state="rrrGGGgrrrGGGg"/>
        <phase duration="3" state="rrryyyyrrryyyy"/>
        <phase duration="2" state="rrrrrrrrrrrrrr"/>
        <phase duration="22" state="GGgrrrrGGgrrrr"/>
        <phase duration="3" state="yyyrrrryyyrrrr"/>
        <phase duration="2" state="rrrrrrrrrrrrrr"/>
    </tlLogic>
    <tlLogic id="j3" type="static" programID="0" offset="0">
        <phase duration="38" state="rrrGGGgrrrGGGg"/>
        <phase duration="3" state="rrryyyyrrryyyy"/>
        <phase duration="2" state="rrrrrrrrrrrrrr"/>
        <phase duration="22" state="GGgrrrrGGgrrrr"/>
        <phase duration="3" state="yyyrrrryyyrrrr"/>
        <phase duration="2" state="rrrrrrrrrrrrrr"/>
    </tlLogic>
</tlLogics>
