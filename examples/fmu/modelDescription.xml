<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription
  fmiVersion="2.0"
  modelName="QuadrupleTank"
  guid="{6b1f9a8e-2c41-4d7a-9a43-7e0c5f2b1d10}"
  description="Quadruple-tank process (Johansson 2000), pump voltages v1, v2 in, lower levels h1, h2 out"
  generationTool="umodel examples/fmu/build_fmu.py"
  variableNamingConvention="flat"
  numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="quadtank" canHandleVariableCommunicationStepSize="true"
                canNotUseMemoryManagementFunctions="true"/>
  <UnitDefinitions>
    <Unit name="V"/>
    <Unit name="cm"><BaseUnit m="1" factor="0.01"/></Unit>
    <Unit name="cm2"><BaseUnit m="2" factor="0.0001"/></Unit>
    <Unit name="cm3/(V.s)"/>
    <Unit name="cm/s2"><BaseUnit m="1" s="-2" factor="0.01"/></Unit>
    <Unit name="s"><BaseUnit s="1"/></Unit>
  </UnitDefinitions>
  <DefaultExperiment startTime="0" stopTime="2000" stepSize="5"/>
  <ModelVariables>
    <ScalarVariable name="v1" valueReference="0" causality="input" variability="continuous" description="pump 1 voltage"><Real start="0" unit="V"/></ScalarVariable>
    <ScalarVariable name="v2" valueReference="1" causality="input" variability="continuous" description="pump 2 voltage"><Real start="0" unit="V"/></ScalarVariable>
    <ScalarVariable name="h1" valueReference="2" causality="output" variability="continuous" initial="exact" description="level of tank 1 (lower left)"><Real start="0" unit="cm"/></ScalarVariable>
    <ScalarVariable name="h2" valueReference="3" causality="output" variability="continuous" initial="exact" description="level of tank 2 (lower right)"><Real start="0" unit="cm"/></ScalarVariable>
    <ScalarVariable name="h3" valueReference="4" causality="local" variability="continuous" initial="exact" description="level of tank 3 (upper left)"><Real start="0" unit="cm"/></ScalarVariable>
    <ScalarVariable name="h4" valueReference="5" causality="local" variability="continuous" initial="exact" description="level of tank 4 (upper right)"><Real start="0" unit="cm"/></ScalarVariable>
    <ScalarVariable name="A1" valueReference="6" causality="parameter" variability="fixed" description="cross-section of tank 1"><Real start="28" unit="cm2"/></ScalarVariable>
    <ScalarVariable name="A2" valueReference="7" causality="parameter" variability="fixed" description="cross-section of tank 2"><Real start="32" unit="cm2"/></ScalarVariable>
    <ScalarVariable name="A3" valueReference="8" causality="parameter" variability="fixed" description="cross-section of tank 3"><Real start="28" unit="cm2"/></ScalarVariable>
    <ScalarVariable name="A4" valueReference="9" causality="parameter" variability="fixed" description="cross-section of tank 4"><Real start="32" unit="cm2"/></ScalarVariable>
    <ScalarVariable name="a1" valueReference="10" causality="parameter" variability="fixed" description="outlet of tank 1"><Real start="0.071" unit="cm2"/></ScalarVariable>
    <ScalarVariable name="a2" valueReference="11" causality="parameter" variability="fixed" description="outlet of tank 2"><Real start="0.057" unit="cm2"/></ScalarVariable>
    <ScalarVariable name="a3" valueReference="12" causality="parameter" variability="fixed" description="outlet of tank 3"><Real start="0.071" unit="cm2"/></ScalarVariable>
    <ScalarVariable name="a4" valueReference="13" causality="parameter" variability="fixed" description="outlet of tank 4"><Real start="0.057" unit="cm2"/></ScalarVariable>
    <ScalarVariable name="k1" valueReference="14" causality="parameter" variability="fixed" description="pump 1 gain"><Real start="3.33" unit="cm3/(V.s)"/></ScalarVariable>
    <ScalarVariable name="k2" valueReference="15" causality="parameter" variability="fixed" description="pump 2 gain"><Real start="3.35" unit="cm3/(V.s)"/></ScalarVariable>
    <ScalarVariable name="gamma1" valueReference="16" causality="parameter" variability="fixed" description="share of pump 1 into tank 1 (the rest into tank 4)"><Real start="0.7"/></ScalarVariable>
    <ScalarVariable name="gamma2" valueReference="17" causality="parameter" variability="fixed" description="share of pump 2 into tank 2 (the rest into tank 3)"><Real start="0.6"/></ScalarVariable>
    <ScalarVariable name="g" valueReference="18" causality="parameter" variability="fixed" description="gravity"><Real start="981" unit="cm/s2"/></ScalarVariable>
    <ScalarVariable name="dt_max" valueReference="19" causality="parameter" variability="fixed" description="longest internal Runge-Kutta step"><Real start="0.5" unit="s"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs>
      <Unknown index="3" dependencies=""/>
      <Unknown index="4" dependencies=""/>
    </Outputs>
  </ModelStructure>
</fmiModelDescription>
