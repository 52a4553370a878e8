<?xml version="1.0" encoding="UTF-8"?>
<!-- motorway3: straight one-way 3-lane motorway, 5 km (benchmark reference network). -->
<nodes xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/nodes_file.xsd">
    <node id="start" x="0.00" y="0.00"/>
    <node id="end" x="5000.00" y="0.00"/>
</nodes>
