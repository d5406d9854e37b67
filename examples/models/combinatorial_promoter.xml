<?xml version="1.0" encoding="UTF-8"?>
<!-- Created by libAntimony version v3.3.0 with libSBML version 5.21.2. -->
<sbml xmlns="http://www.sbml.org/sbml/level3/version2/core" level="3" version="2">
  <model metaid="combinatorial_promoter" id="combinatorial_promoter">
    <listOfCompartments>
      <compartment id="cell" spatialDimensions="3" size="1" constant="true"/>
    </listOfCompartments>
    <listOfSpecies>
      <species id="x0" compartment="cell" initialConcentration="1" hasOnlySubstanceUnits="false" boundaryCondition="false" constant="false"/>
      <species id="x1" compartment="cell" initialConcentration="1" hasOnlySubstanceUnits="false" boundaryCondition="false" constant="false"/>
      <species id="x2" compartment="cell" initialConcentration="0" hasOnlySubstanceUnits="false" boundaryCondition="false" constant="false"/>
      <species id="x3" compartment="cell" initialConcentration="0" hasOnlySubstanceUnits="false" boundaryCondition="false" constant="false"/>
      <species id="x4" compartment="cell" initialConcentration="1" hasOnlySubstanceUnits="false" boundaryCondition="false" constant="false"/>
      <species id="x5" compartment="cell" initialConcentration="0" hasOnlySubstanceUnits="false" boundaryCondition="false" constant="false"/>
      <species id="x6" compartment="cell" initialConcentration="0" hasOnlySubstanceUnits="false" boundaryCondition="false" constant="false"/>
      <species id="x7" compartment="cell" initialConcentration="0" hasOnlySubstanceUnits="false" boundaryCondition="false" constant="false"/>
      <species id="x8" compartment="cell" initialConcentration="1" hasOnlySubstanceUnits="false" boundaryCondition="false" constant="false"/>
      <species id="x9" compartment="cell" initialConcentration="0" hasOnlySubstanceUnits="false" boundaryCondition="false" constant="false"/>
      <species id="x10" compartment="cell" initialConcentration="0" hasOnlySubstanceUnits="false" boundaryCondition="false" constant="false"/>
    </listOfSpecies>
    <listOfParameters>
      <parameter id="u0" value="0.01" constant="true"/>
      <parameter id="u1" value="0.01" constant="true"/>
      <parameter id="k1f" value="0.01" constant="true"/>
      <parameter id="k1r" value="0.09" constant="true"/>
      <parameter id="k2f" value="0.005" constant="true"/>
      <parameter id="k2r" value="0.2" constant="true"/>
      <parameter id="k3f" value="0.55" constant="true"/>
      <parameter id="k3r" value="0.1" constant="true"/>
      <parameter id="k4f" value="0.184" constant="true"/>
      <parameter id="k4r" value="0.002" constant="true"/>
      <parameter id="k5f" value="0.092" constant="true"/>
      <parameter id="k5r" value="0.25" constant="true"/>
      <parameter id="k6f" value="0.82" constant="true"/>
      <parameter id="k6r" value="0.15" constant="true"/>
      <parameter id="k7f" value="0.85" constant="true"/>
      <parameter id="k7r" value="0.1" constant="true"/>
      <parameter id="k8f" value="0.1" constant="true"/>
      <parameter id="delta" value="0.1" constant="true"/>
    </listOfParameters>
    <listOfReactions>
      <reaction id="R1" reversible="true">
        <listOfReactants>
          <speciesReference species="x0" stoichiometry="1" constant="true"/>
        </listOfReactants>
        <listOfProducts>
          <speciesReference species="x2" stoichiometry="1" constant="true"/>
        </listOfProducts>
        <kineticLaw>
          <math xmlns="http://www.w3.org/1998/Math/MathML">
            <apply>
              <minus/>
              <apply>
                <times/>
                <ci> k1f </ci>
                <ci> x0 </ci>
                <ci> u0 </ci>
              </apply>
              <apply>
                <times/>
                <ci> k1r </ci>
                <ci> x2 </ci>
              </apply>
            </apply>
          </math>
        </kineticLaw>
      </reaction>
      <reaction id="R2" reversible="true">
        <listOfReactants>
          <speciesReference species="x1" stoichiometry="1" constant="true"/>
        </listOfReactants>
        <listOfProducts>
          <speciesReference species="x3" stoichiometry="1" constant="true"/>
        </listOfProducts>
        <kineticLaw>
          <math xmlns="http://www.w3.org/1998/Math/MathML">
            <apply>
              <minus/>
              <apply>
                <times/>
                <ci> k2f </ci>
                <ci> x1 </ci>
                <ci> u1 </ci>
              </apply>
              <apply>
                <times/>
                <ci> k2r </ci>
                <ci> x3 </ci>
              </apply>
            </apply>
          </math>
        </kineticLaw>
      </reaction>
      <reaction id="R3" reversible="true">
        <listOfReactants>
          <speciesReference species="x2" stoichiometry="1" constant="true"/>
          <speciesReference species="x4" stoichiometry="1" constant="true"/>
        </listOfReactants>
        <listOfProducts>
          <speciesReference species="x5" stoichiometry="1" constant="true"/>
        </listOfProducts>
        <kineticLaw>
          <math xmlns="http://www.w3.org/1998/Math/MathML">
            <apply>
              <minus/>
              <apply>
                <times/>
                <ci> k3f </ci>
                <ci> x2 </ci>
                <ci> x4 </ci>
              </apply>
              <apply>
                <times/>
                <ci> k3r </ci>
                <ci> x5 </ci>
              </apply>
            </apply>
          </math>
        </kineticLaw>
      </reaction>
      <reaction id="R4" reversible="true">
        <listOfReactants>
          <speciesReference species="x1" stoichiometry="1" constant="true"/>
          <speciesReference species="x4" stoichiometry="1" constant="true"/>
        </listOfReactants>
        <listOfProducts>
          <speciesReference species="x6" stoichiometry="1" constant="true"/>
        </listOfProducts>
        <kineticLaw>
          <math xmlns="http://www.w3.org/1998/Math/MathML">
            <apply>
              <minus/>
              <apply>
                <times/>
                <ci> k4f </ci>
                <ci> x1 </ci>
                <ci> x4 </ci>
              </apply>
              <apply>
                <times/>
                <ci> k4r </ci>
                <ci> x6 </ci>
              </apply>
            </apply>
          </math>
        </kineticLaw>
      </reaction>
      <reaction id="R5" reversible="true">
        <listOfReactants>
          <speciesReference species="x1" stoichiometry="1" constant="true"/>
          <speciesReference species="x5" stoichiometry="1" constant="true"/>
        </listOfReactants>
        <listOfProducts>
          <speciesReference species="x7" stoichiometry="1" constant="true"/>
        </listOfProducts>
        <kineticLaw>
          <math xmlns="http://www.w3.org/1998/Math/MathML">
            <apply>
              <minus/>
              <apply>
                <times/>
                <ci> k5f </ci>
                <ci> x1 </ci>
                <ci> x5 </ci>
              </apply>
              <apply>
                <times/>
                <ci> k5r </ci>
                <ci> x7 </ci>
              </apply>
            </apply>
          </math>
        </kineticLaw>
      </reaction>
      <reaction id="R6" reversible="true">
        <listOfReactants>
          <speciesReference species="x2" stoichiometry="1" constant="true"/>
          <speciesReference species="x6" stoichiometry="1" constant="true"/>
        </listOfReactants>
        <listOfProducts>
          <speciesReference species="x7" stoichiometry="1" constant="true"/>
        </listOfProducts>
        <kineticLaw>
          <math xmlns="http://www.w3.org/1998/Math/MathML">
            <apply>
              <minus/>
              <apply>
                <times/>
                <ci> k6f </ci>
                <ci> x2 </ci>
                <ci> x6 </ci>
              </apply>
              <apply>
                <times/>
                <ci> k6r </ci>
                <ci> x7 </ci>
              </apply>
            </apply>
          </math>
        </kineticLaw>
      </reaction>
      <reaction id="R7" reversible="true">
        <listOfReactants>
          <speciesReference species="x5" stoichiometry="1" constant="true"/>
          <speciesReference species="x8" stoichiometry="1" constant="true"/>
        </listOfReactants>
        <listOfProducts>
          <speciesReference species="x9" stoichiometry="1" constant="true"/>
        </listOfProducts>
        <kineticLaw>
          <math xmlns="http://www.w3.org/1998/Math/MathML">
            <apply>
              <minus/>
              <apply>
                <times/>
                <ci> k7f </ci>
                <ci> x5 </ci>
                <ci> x8 </ci>
              </apply>
              <apply>
                <times/>
                <ci> k7r </ci>
                <ci> x9 </ci>
              </apply>
            </apply>
          </math>
        </kineticLaw>
      </reaction>
      <reaction id="R8" reversible="true">
        <listOfReactants>
          <speciesReference species="x9" stoichiometry="1" constant="true"/>
        </listOfReactants>
        <listOfProducts>
          <speciesReference species="x5" stoichiometry="1" constant="true"/>
          <speciesReference species="x8" stoichiometry="1" constant="true"/>
          <speciesReference species="x10" stoichiometry="1" constant="true"/>
        </listOfProducts>
        <kineticLaw>
          <math xmlns="http://www.w3.org/1998/Math/MathML">
            <apply>
              <times/>
              <ci> k8f </ci>
              <ci> x9 </ci>
            </apply>
          </math>
        </kineticLaw>
      </reaction>
      <reaction id="R9" reversible="true">
        <listOfProducts>
          <speciesReference species="x1" stoichiometry="1" constant="true"/>
        </listOfProducts>
        <listOfModifiers>
          <modifierSpeciesReference species="x10"/>
        </listOfModifiers>
        <kineticLaw>
          <math xmlns="http://www.w3.org/1998/Math/MathML">
            <apply>
              <times/>
              <cn> 0.2 </cn>
              <ci> x10 </ci>
            </apply>
          </math>
        </kineticLaw>
      </reaction>
      <reaction id="R10" reversible="true">
        <listOfReactants>
          <speciesReference species="x3" stoichiometry="1" constant="true"/>
        </listOfReactants>
        <kineticLaw>
          <math xmlns="http://www.w3.org/1998/Math/MathML">
            <apply>
              <times/>
              <cn> 0.2 </cn>
              <ci> x3 </ci>
            </apply>
          </math>
        </kineticLaw>
      </reaction>
      <reaction id="R11" reversible="true">
        <listOfReactants>
          <speciesReference species="x10" stoichiometry="1" constant="true"/>
        </listOfReactants>
        <kineticLaw>
          <math xmlns="http://www.w3.org/1998/Math/MathML">
            <apply>
              <times/>
              <ci> delta </ci>
              <ci> x10 </ci>
            </apply>
          </math>
        </kineticLaw>
      </reaction>
    </listOfReactions>
  </model>
</sbml>
